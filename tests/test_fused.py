"""The hash encoding and density network with a hand-derived backward pass (``fields.fused``):
values and gradients against an independent float64 numpy evaluation of the same network, whose
table gradient is its own scatter of the corner weights; finite differences of the float64 model
check that reference; in the field, the same gradients as Dr.Jit's AD of the tensor products."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import TINY_HASH
from mi_nerf import fields
from mi_nerf.fields import encoding, fused

M = 257


@pytest.fixture
def case(rng):
    grid = encoding.hash_grid(3, 2, 8, 3, 24, seed=2)   # dense and hashed levels (2^8 vertices)
    table = rng.normal(0.0, 0.5, dr.width(grid.data)).astype(np.float32)
    weights = [rng.normal(0.0, 0.4, shape).astype(np.float32) for shape in ((8, 6), (8, 1), (3, 8), (3, 1))]
    u = rng.uniform(0.0, 1.0, (3, M)).astype(np.float32)
    g = rng.normal(size=(3, M))      # dLoss / dz
    return grid, table, weights, u, g


def corner_matrix(grid, u):
    """(L n, T) float64 S with f = S T (the features are linear in the table)."""
    n, size = grid.n_features_per_level, dr.width(grid.data)
    s = np.zeros((grid.n_levels * n, M, size))
    for level in range(grid.n_levels):
        _, corners = encoding.level_corners(grid, mi.Vector3f(u), level)
        for _, index, wk in corners:
            idx = np.array(index)
            w = np.prod([np.array(v, np.float64) for v in wk], axis=0)
            for k in range(n):
                np.add.at(s[level * n + k], (np.arange(M), idx * n + k), w)
    return s


def reference(grid, table, weights, u, g):
    """float64: (z (K, M), the gradients of sum(g z) to table, w0, b0, w1, b1)."""
    w0, b0, w1, b1 = (w.astype(np.float64) for w in weights)
    s = corner_matrix(grid, u)
    f = np.einsum("fmt,t->fm", s, table.astype(np.float64))
    h = w0 @ f + b0
    z = w1 @ np.maximum(h, 0.0) + b1
    dh = (h > 0) * (w1.T @ g)
    df = w0.T @ dh
    return z, [np.einsum("fm,fmt->t", df, s), dh @ f.T, dh.sum(1, keepdims=True), g @ np.maximum(h, 0).T,
               g.sum(1, keepdims=True)]


def run(grid, table, weights, u, g):
    args = [mi.Float(table)] + [mi.TensorXf(w) for w in weights]
    for a in args:
        dr.enable_grad(a)
    z = fused.density_network(grid, *args, mi.Vector3f(u))
    loss = dr.sum(sum(zk * mi.Float(gk.astype(np.float32)) for zk, gk in zip(z, g)), axis=None)
    dr.backward(loss)
    return np.array([np.array(v) for v in z]), [np.asarray(dr.grad(a)).reshape(a.shape if isinstance(
        a, mi.TensorXf) else -1) for a in args]


def test_values_and_gradients_match_a_float64_reference(case):
    z_ref, grads_ref = reference(*case)
    z, grads = run(*case)
    np.testing.assert_allclose(z, z_ref, rtol=1e-5, atol=1e-5)
    for name, got, want in zip(("table", "w0", "b0", "w1", "b1"), grads, grads_ref):
        assert np.abs(want).max() > 1.0, name   # (a gradient that is there)
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4 * np.abs(want).max(), err_msg=name)


def test_the_reference_matches_finite_differences(case):
    grid, table, weights, u, g = case
    _, grads = reference(*case)
    t = table.astype(np.float64)

    def loss(tab, w0):
        z, _ = reference(grid, tab, [w0, *weights[1:]], u, g)
        return float((g * z).sum())
    eps = 1e-3
    for i in np.argsort(-np.abs(grads[0]))[:3]:   # the table entries with the largest gradients
        e = np.zeros_like(t)
        e[i] = eps
        assert (loss(t + e, weights[0]) - loss(t - e, weights[0])) / (2 * eps) == pytest.approx(grads[0][i], rel=1e-3)
    w0 = weights[0].astype(np.float64)
    e = np.zeros_like(w0)
    e[2, 1] = eps
    assert (loss(t, w0 + e) - loss(t, w0 - e)) / (2 * eps) == pytest.approx(grads[1][2, 1], rel=1e-3)


@pytest.mark.parametrize("shading", ["deferred", "sample"])
def test_the_field_gives_the_gradients_of_the_tensor_products(rng, monkeypatch, shading):
    """The hash field's training evaluation (the fused operation) against the same field with
    Dr.Jit's AD of the tensor products: equal losses and gradients to every parameter, with the
    colour network on the composited channels (deferred) or on each sample's features."""
    f = fields.HashField(**TINY_HASH, shading=shading, seed=3)
    for k, v in f.params.items():
        f.params[k] = mi.TensorXf(np.asarray(v) + rng.normal(0, 0.3 if k == "grid" else 0.1, v.shape).astype(np.float32))
    x = mi.Point3f(rng.uniform(-1.6, 1.6, (3, 301)).astype(np.float32))   # some outside the box
    d = dr.normalize(mi.Vector3f(0.3, -0.5, 0.8))

    def gradients():
        p = {k: mi.TensorXf(v) for k, v in f.params.items()}
        for v in p.values():
            dr.enable_grad(v)
        with f.using(p):
            sigma, rgb = f(x, d)
            loss = dr.sum(dr.log(1.0 + sigma) + 2.0 * rgb.x - rgb.y, axis=None)
        dr.backward(loss)
        return float(loss[0]), {k: np.asarray(dr.grad(v)) for k, v in p.items()}
    loss, grads = gradients()
    monkeypatch.setattr(fused, "applies", lambda u: False)
    loss_ad, grads_ad = gradients()
    assert loss == pytest.approx(loss_ad, rel=1e-6)
    for k, want in grads_ad.items():
        assert np.abs(want).max() > 0, k
        np.testing.assert_allclose(grads[k], want, rtol=1e-4, atol=1e-5 * np.abs(want).max(), err_msg=k)
