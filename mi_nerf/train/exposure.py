"""Per-frame exposure: what a phone's automatic exposure and white balance change between
frames, learned with the field (as Instant-NGP's per-image exposure and nerfacto's
appearance codes absorb it), so that the field need not.

Each training image i has a learned log-gain g_i per colour channel; a ray of image i is
rendered as

    C_i = C * exp(g_i - mean_j g_j)          (sRGB, after compositing)

The mean is taken out, so the field learns the frames' average appearance, which is what
evaluation and every render show (a held-out frame's own exposure is unknown: its score
includes that difference). A gain on sRGB values stands for a gain on linear radiance
e (e^(1/2.4) on sRGB's power segment, which holds nearly all pixels).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

NAME = "exposure"   # the parameter's name in the optimiser and the checkpoint


def initial(images: int) -> mi.TensorXf:
    """Zero log-gains, (images, 3)."""
    return dr.zeros(mi.TensorXf, (images, 3))


def gains(log_gain: mi.TensorXf, image) -> mi.Color3f:
    """exp(g_i - mean g) per ray of training image ``image`` (``mi.UInt32``)."""
    n = log_gain.shape[0]
    flat = log_gain.array
    channels = []
    for c in range(3):
        g = dr.gather(mi.Float, flat, image * 3 + c)
        mean = dr.sum(dr.gather(mi.Float, flat, dr.arange(mi.UInt32, n) * 3 + c)) * (1.0 / n)
        channels.append(dr.exp(g - mean))
    return mi.Color3f(*channels)


def normalised(log_gain) -> np.ndarray:
    """(images, 3) float64 gains with the mean taken out, as rendering applies them."""
    g = np.asarray(log_gain, np.float64).reshape(-1, 3)
    return np.exp(g - g.mean(0))
