"""Image metrics against closed forms: PSNR, and a held-out frame scored at its own exposure
(the gain fitted on one half, scored on the other)."""
import math

import numpy as np
import pytest

from mi_nerf.train import metrics


def test_psnr_is_minus_ten_log_mse():
    a = np.zeros((4, 4, 3))
    assert metrics.psnr(a, a + 0.1) == pytest.approx(20.0)
    assert metrics.psnr(a, a) == math.inf


def test_fitted_gain_is_least_squares_per_channel():
    rng = np.random.default_rng(0)
    render = rng.uniform(0.1, 0.9, (6, 8, 3))
    truth = rng.uniform(0.1, 0.9, (6, 8, 3))
    gain = metrics.fitted_gain(render, truth)
    for c in range(3):
        g = np.linspace(0.0, 2.0, 20001)
        loss = ((g[:, None] * render[..., c].ravel() - truth[..., c].ravel()) ** 2).sum(1)
        assert gain[c] == pytest.approx(g[np.argmin(loss)], abs=1e-4)
    assert metrics.fitted_gain(np.zeros((2, 2, 3)), truth[:2, :2])[0] == 1.0


def test_a_frame_at_another_exposure_scores_at_its_own():
    """A render off by a per-channel gain (a phone's exposure and white balance): the plain PSNR
    pays for the gain, the own-exposure PSNR sees the right half's remaining error only (here
    noise of sigma 0.01 on the truth: 40 dB), the gain taken from the left half."""
    rng = np.random.default_rng(1)
    render = rng.uniform(0.1, 0.7, (32, 64, 3))
    truth = np.clip(render * np.array([1.25, 0.9, 1.1]) + rng.normal(0, 0.01, render.shape), 0, 1)
    assert metrics.psnr(render, truth) < 24.0
    own = metrics.psnr_own_exposure(render, truth)
    right = truth[:, 32:] - np.clip(render[:, 32:] * np.array([1.25, 0.9, 1.1]), 0, 1)
    assert own == pytest.approx(-10 * np.log10((right ** 2).mean()), abs=0.1)
    assert 39.0 < own < 41.0
