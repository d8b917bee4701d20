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
