"""The frequency encoding against its formula, evaluated in float64 numpy."""
import math

import mitsuba as mi
import numpy as np
import pytest

from mi_nerf import encoding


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
