"""The frequency encoding against its formula, evaluated in float64 numpy; the hash encoding's
position gradient (a Jacobian formed in its forward pass) against Dr.Jit's AD and differences."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_nerf.fields import encoding


def reference(p, n_freqs):
    out = [p[:, k] for k in range(3)]
    for level in range(n_freqs):
        out += [np.sin(2.0 ** level * math.pi * p[:, k]) for k in range(3)]
        out += [np.cos(2.0 ** level * math.pi * p[:, k]) for k in range(3)]
    return np.stack(out, -1)


@pytest.mark.parametrize("n_freqs", [1, 4, 10])
def test_matches_formula_inside_the_box(rng, n_freqs):
    p = rng.uniform(-1.5, 1.5, (500, 3)).astype(np.float32)
    got = np.stack([np.array(f) for f in encoding.frequency(mi.Vector3f(p.T), n_freqs)], -1)
    assert got.shape == (500, encoding.frequency_width(3, n_freqs)) == (500, 3 + 6 * n_freqs)
    # The input p is float32; the reference takes the same (exactly representable) values.
    np.testing.assert_allclose(got, reference(p.astype(np.float64), n_freqs), atol=2e-6)


def test_far_positions_keep_accuracy(rng):
    """At L=10 and |p| ~ 1e3 a naive float32 sin(2^9 pi p) is off by O(1); exact reduction is not."""
    p = rng.uniform(-1000.0, 1000.0, (200, 3)).astype(np.float32)
    got = np.stack([np.array(f) for f in encoding.frequency(mi.Vector3f(p.T), 10)], -1)
    assert np.all(np.isfinite(got)) and np.all(np.abs(got[:, 3:]) <= 1.0)
    np.testing.assert_allclose(got, reference(p.astype(np.float64), 10), atol=1e-5, rtol=1e-6)


def test_identity_is_raw_input():
    got = encoding.identity(mi.Vector3f([0.5], [-2.0], [3.0]))
    assert [float(g[0]) for g in got] == [0.5, -2.0, 3.0]


def _grids_own(grid, table, u) -> list:
    """The grid's own evaluation (``drjit.hashgrid``) of u, reading ``table``."""
    held, grid.data = grid.data, table
    f = list(grid(u))
    grid.data = held
    return f


def _hash_features(grid, table, u, ours: bool):
    """Features, and the gradients of sum_i g_i . f_i with respect to u and the table, by
    ``hash_grid_features`` (ours) or by Dr.Jit's AD through the grid's own evaluation."""
    u, table = mi.Vector3f(u), mi.Float(table)
    dr.enable_grad(u, table)
    f = encoding.hash_grid_features(grid, table, u) if ours else _grids_own(grid, table, u)
    g = np.cos(np.arange(len(f) * dr.width(u))).reshape(len(f), -1)  # a fixed upstream gradient
    dr.backward(sum(dr.sum(fi * mi.Float(gi.astype(np.float32))) for fi, gi in zip(f, g)))
    return np.array([np.array(fi) for fi in f]), np.array(dr.grad(u)), np.array(dr.grad(table))


def test_hash_features_position_gradient_matches_ad_and_differences(rng):
    """Dense and hashed levels (a 2^10 table from resolution 12 on): the same features as the
    grid's, gradients as Dr.Jit's AD of its interpolation, and central differences of the
    features (away from cell faces, where they are trilinear)."""
    grid = encoding.hash_grid(levels=4, features=2, log2_table=10, base_resolution=4, max_resolution=24, seed=1)
    table = rng.normal(0.0, 1.0, dr.width(grid.data)).astype(np.float32)
    u = rng.uniform(0.0, 1.0, (3, 400)).astype(np.float32)
    f, du, dtable = _hash_features(grid, table, u, ours=True)
    f_ad, du_ad, dtable_ad = _hash_features(grid, table, u, ours=False)
    np.testing.assert_array_equal(f, f_ad)
    np.testing.assert_allclose(du, du_ad, rtol=1e-5, atol=1e-5 * np.abs(du_ad).max())
    np.testing.assert_allclose(dtable, dtable_ad, rtol=1e-5, atol=1e-6)
    assert np.abs(du).max() > 1.0  # (not zero by accident)

    # d f / d u_k by central differences, in float64 from float32 features of u +- h e_k
    h = 1e-3
    scales = [grid._level_scale(level) for level in range(grid.n_levels)]
    g = np.cos(np.arange(f.size)).reshape(f.shape)
    # the six point sets u -+ h e_k side by side, evaluated at once: (3, 6 * M) and (F, 6, M)
    shifted = np.concatenate([u + sign * h * np.eye(3, dtype=np.float32)[:, k:k + 1] for k in range(3) for sign in (-1, 1)], axis=1)
    f_shifted = _hash_features(grid, table, shifted, ours=False)[0].astype(np.float64).reshape(len(f), 6, -1)
    for k in range(3):
        lo, hi = shifted.reshape(3, 6, -1)[k, 2 * k:2 * k + 2]
        same_cell = np.all([np.floor(lo * s + 0.5) == np.floor(hi * s + 0.5) for s in scales], axis=0)
        want = np.sum(g * (f_shifted[:, 2 * k + 1] - f_shifted[:, 2 * k]) / (2 * h), axis=0)
        assert same_cell.sum() > 100
        np.testing.assert_allclose(du[k][same_cell], want[same_cell], rtol=1e-3, atol=2e-3 * np.abs(want).max())


def test_hash_features_without_position_gradients_are_the_grids(rng):
    """Where u carries no gradients: the grid's own evaluation, and its table gradient."""
    grid = encoding.hash_grid(levels=3, features=2, log2_table=8, base_resolution=4, max_resolution=16, seed=2)
    table = mi.Float(rng.normal(0.0, 1.0, dr.width(grid.data)).astype(np.float32))
    dr.enable_grad(table)
    u = mi.Vector3f(rng.uniform(0.0, 1.0, (3, 50)).astype(np.float32))
    f = encoding.hash_grid_features(grid, table, u)
    want = _grids_own(grid, dr.detach(table), u)
    np.testing.assert_array_equal(np.array([np.array(v) for v in f]), np.array([np.array(v) for v in want]))
    dr.backward(dr.sum(f[0]))
    assert np.abs(np.array(dr.grad(table))).sum() > 0
