"""Volume rendering against closed forms and a float64 numpy reference."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_nerf import compositing, sampler, volume


def numpy_composite(sigma, rgb, t, delta, bg):
    """Float64 reference: sigma, t, delta (R, S); rgb (R, S, 3)."""
    tau = sigma * delta
    trans = np.exp(-np.concatenate([np.zeros((len(tau), 1)), np.cumsum(tau, 1)[:, :-1]], 1))
    w = trans * (1 - np.exp(-tau))
    return (w[..., None] * rgb).sum(1) + (1 - w.sum(1))[:, None] * bg, (w * t).sum(1), w.sum(1)


class Slab:
    """Density ``sigma`` for a <= x < b (along any ray), colour constant: a closed-form field."""
    kind = "slab"

    def __init__(self, sigma, a, b, color=(0.2, 0.5, 0.8)):
        self.sigma, self.a, self.b, self.color = sigma, a, b, color

    def __call__(self, x, d):
        inside = (x.x >= self.a) & (x.x < self.b)
        return dr.select(inside, mi.Float(self.sigma), 0.0), mi.Color3f(self.color) + 0 * x.x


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
