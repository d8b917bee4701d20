"""Compositing (volume rendering quadrature), dense and packed: closed forms, a float64 numpy
reference, finite differences for the gradients (the distortion loss's too)."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from analytic import Slab, numpy_composite, packed
from mi_nerf.render import compositing, sampler, volume


def render_slab(sigma, a, b, samples, near=0.0, far=4.0):
    o, d = mi.Point3f(0, 0, 0), mi.Vector3f(1, 0, 0)
    return volume.render_rays(Slab(sigma, a, b), o, d, near, far, samples, mi.Color3f(1.0))


@pytest.mark.parametrize("sigma", [0.0, 0.3, 2.0, 50.0])
def test_constant_density_slab_closed_form(sigma):
    # Bins of width 4/400 = 0.01 align with the slab [1, 2.5): exactly 150 bins inside.
    out = render_slab(sigma, 1.0, 2.5, 400)
    opacity = 1 - np.exp(-sigma * 1.5)
    assert out.opacity[0] == pytest.approx(opacity, rel=5e-5, abs=1e-6)  # float32 sums of 150 terms
    expected = opacity * np.array([0.2, 0.5, 0.8]) + (1 - opacity)
    np.testing.assert_allclose(np.array(out.rgb).ravel(), expected, rtol=5e-5, atol=1e-6)


def test_empty_gives_background_exactly_and_opaque_wall_its_colour():
    empty = render_slab(0.0, 1.0, 2.0, 64)
    assert np.array(empty.rgb).ravel().tolist() == [1.0, 1.0, 1.0]
    assert empty.opacity[0] == 0.0 and empty.depth[0] == 0.0
    wall = render_slab(1e6, 1.0, 4.0, 64)
    np.testing.assert_allclose(np.array(wall.rgb).ravel(), [0.2, 0.5, 0.8], rtol=1e-6)
    assert wall.opacity[0] == pytest.approx(1.0)
    w = np.array(wall.weights)
    first = np.argmax(w > 0)
    assert w[first] == pytest.approx(1.0) and np.all(w[first + 1:] == 0.0)  # T exactly 0 behind
    assert wall.depth[0] == pytest.approx(1.0 + 4.0 / 64 / 2, abs=4.0 / 64)


@pytest.mark.parametrize("samples", [1, 7, 192, 1024, 4096])
def test_matches_float64_reference(rng, samples):
    rays = 6
    sigma = rng.exponential(3.0, (rays, samples)) * (rng.random((rays, samples)) < 0.3)
    rgb = rng.random((rays, samples, 3))
    near, far = 2.0, 6.0
    t = near + (np.arange(samples) + 0.5) * (far - near) / samples
    t = np.broadcast_to(t, (rays, samples))
    delta = np.full((rays, samples), (far - near) / samples)
    bg = np.array([0.3, 0.6, 0.9])
    out = compositing.composite(mi.Float(sigma.ravel()), mi.Color3f(rgb.reshape(-1, 3).T),
                                mi.Float(t.ravel()), mi.Float(delta.ravel()), samples, mi.Color3f(bg))
    ref_rgb, ref_depth, ref_opacity = numpy_composite(sigma, rgb, t, delta, bg)
    np.testing.assert_allclose(np.array(out.rgb).T, ref_rgb, atol=2e-5)
    np.testing.assert_allclose(np.array(out.opacity), ref_opacity, atol=2e-5)
    np.testing.assert_allclose(np.array(out.depth), ref_depth, rtol=2e-5, atol=2e-4)


def test_stratified_samples_cover_the_range():
    s = sampler.stratified(2, 4, 2.0, 6.0)
    np.testing.assert_allclose(np.array(s.t), [2.5, 3.5, 4.5, 5.5] * 2)
    np.testing.assert_allclose(np.array(s.delta), 1.0)
    j = sampler.uniform_jitter(8, 3)
    s = sampler.stratified(2, 4, 2.0, 6.0, jitter=j)
    t = np.array(s.t).reshape(2, 4)
    assert np.all((t >= [2, 3, 4, 5]) & (t < [3, 4, 5, 6]))
    assert not np.allclose(np.array(sampler.uniform_jitter(8, 3)), np.array(sampler.uniform_jitter(8, 4)))


@pytest.mark.parametrize("sigma", [0.0, 1.0, 1e3, 1e6, 1e30])
def test_values_and_gradients_finite_for_extreme_densities(sigma):
    s = mi.Float(np.full(64, sigma, np.float32))
    c = mi.Color3f(0.5)
    dr.enable_grad(s, c)
    out = compositing.composite(s, c + 0 * s, mi.Float(np.linspace(2, 6, 64)), mi.Float(np.full(64, 4 / 64)),
                                64, mi.Color3f(1.0))
    dr.backward(dr.sum(out.rgb.x + out.depth + out.opacity))
    for v in (out.rgb.x, out.depth, out.opacity, dr.grad(s), dr.grad(c).x):
        assert np.all(np.isfinite(np.array(v)))


def test_near_almost_far_and_one_sample():
    out = render_slab(5.0, 0.0, 10.0, 1, near=2.0, far=2.0 + 1e-6)
    assert out.opacity[0] == pytest.approx(1 - np.exp(-5.0 * 1e-6), rel=1e-2)
    assert np.all(np.isfinite(np.array(out.rgb)))
    one = render_slab(2.0, 0.0, 10.0, 1, near=1.0, far=2.0)
    assert one.opacity[0] == pytest.approx(1 - np.exp(-2.0), rel=1e-6)
    assert one.depth[0] == pytest.approx(1.5 * (1 - np.exp(-2.0)), rel=1e-6)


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


@pytest.mark.parametrize("stop, own", [(0.0, False), (1e-2, False), (1e-2, True)])
def test_distortion_matches_float64_and_finite_differences(rng, stop, own):
    """Each ray's distortion equals the double sum in float64, and the gradient of a loss
    mixing it with the composited outputs equals central differences (also where rays
    stop early: what lies behind the stop counts for neither). ``own``: measured in
    coordinates of its own (u, du: a contracted march's s and ds), not in t and delta."""
    counts = [7, 0, 12, 1, 30]
    n = sum(counts)
    sigma = rng.exponential(6.0, n)
    delta = rng.uniform(0.02, 0.08, n)
    t = np.concatenate([2.0 + np.cumsum(delta[sum(counts[:r]):sum(counts[:r + 1])]) for r in range(len(counts))])
    values = rng.random((2, n))
    # Own coordinates: a monotone map of t (as s is of t beyond the box), intervals of their own.
    u, du = (8.0 - 16.0 / t, rng.uniform(0.01, 0.05, n)) if own else (t, delta)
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
                + np.sum(numpy_distortion(*sub, u[sel], du[sel]) * g_dist))

    s_dr = mi.Float(sigma)
    dr.enable_grad(s_dr)
    acc, depth, opacity, dist = compositing.accumulate_packed(
        s_dr, tuple(mi.Float(v) for v in values), packed(counts, t, delta), stop,
        distortion=(mi.Float(u), mi.Float(du)) if own else True)
    np.testing.assert_allclose(np.array(dist), numpy_distortion(k, sigma[sel], t[sel], delta[sel], u[sel], du[sel]),
                               rtol=1e-5, atol=1e-6)
    one = sum(counts[:3])  # ray 3 has one sample: w^2 du / 3; ray 1 none
    w = 1 - np.exp(-sigma[one] * delta[one])
    assert np.array(dist)[1] == 0.0 and np.array(dist)[3] == pytest.approx(w * w * du[one] / 3, rel=1e-5)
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


def reference(counts, sigma, rgb, t, delta, bg):
    """Float64 composite of ragged rays (numpy_composite per ray): rgb (R, 3), depth, opacity."""
    out, start = [], 0
    for c in counts:
        sl = slice(start, start + c)
        out.append(numpy_composite(sigma[None, sl], rgb[None, sl], t[None, sl], delta[None, sl], bg))
        start += c
    return (np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out]),
            np.concatenate([o[2] for o in out]))


def numpy_distortion(counts, sigma, t, delta, u=None, du=None):
    """Float64 Mip-NeRF 360 distortion per ray, by its definition (the double sum), in the
    coordinates u, du (default: t, delta); the weights from sigma delta."""
    u, du = (t, delta) if u is None else (u, du)
    out, start = [], 0
    for c in counts:
        sl = slice(start, start + c)
        tau = sigma[sl] * delta[sl]
        w = np.exp(-np.concatenate([[0.0], np.cumsum(tau)[:-1]])) * (1 - np.exp(-tau))
        us = u[sl]
        out.append(np.sum(w[:, None] * w[None, :] * np.abs(us[:, None] - us[None, :]))
                   + np.sum(w ** 2 * du[sl]) / 3.0)
        start += c
    return np.array(out)
