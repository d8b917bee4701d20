"""Image metrics on sRGB images in [0, 1] (float arrays (H, W, 3))."""
from __future__ import annotations

import math

import numpy as np
from skimage.metrics import structural_similarity


def mse_to_psnr(mse: float) -> float:
    """PSNR in dB for a peak value of 1; inf for a perfect match."""
    return math.inf if mse <= 0 else -10.0 * math.log10(mse)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return mse_to_psnr(float(np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)))


def ssim(a: np.ndarray, b: np.ndarray) -> float:
    """SSIM (scikit-image, Gaussian-weighted as in the NeRF papers' evaluation)."""
    return float(structural_similarity(np.asarray(a, np.float64), np.asarray(b, np.float64),
                                       channel_axis=-1, data_range=1.0, gaussian_weights=True,
                                       sigma=1.5, use_sample_covariance=False))


def fitted_gain(render: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(3,) the per-channel gain g minimising sum (g render - truth)^2 over the pixels given (the
    exposure model of ``train.exposure``: a gain on sRGB values); 1 for a black channel."""
    r, t = np.asarray(render, np.float64).reshape(-1, 3), np.asarray(truth, np.float64).reshape(-1, 3)
    power = (r * r).sum(0)
    return np.where(power > 0, (r * t).sum(0) / np.where(power > 0, power, 1.0), 1.0)


def psnr_own_exposure(render: np.ndarray, truth: np.ndarray) -> float:
    """The PSNR of a held-out frame at its own exposure, as NeRF-W and nerfstudio score one
    whose appearance the training never saw: the gain (``fitted_gain``) fitted on the image's
    left half, the PSNR of the gained render (clipped to [0, 1]) on its right half."""
    half = np.asarray(render).shape[1] // 2
    gain = fitted_gain(render[:, :half], truth[:, :half])
    return psnr(np.clip(np.asarray(render, np.float64)[:, half:] * gain, 0.0, 1.0), truth[:, half:])
