"""Drawing training rays: uniformly, and by an error map."""
import numpy as np

from mi_nerf.train import batches


def test_every_pixel_of_a_large_split_can_be_drawn():
    import drjit as dr
    import mitsuba as mi
    n, h, w = 100, 400, 400  # 16 M pixels, more than 2^23
    draws = 1 << 21
    rng = mi.PCG32(size=draws, initstate=mi.UInt64(dr.arange(mi.UInt32, draws)), initseq=mi.UInt64(5))
    pixel = np.array(batches.draw_pixels(rng, n * h * w)).astype(np.int64)
    assert pixel.min() >= 0 and pixel.max() < n * h * w
    # Scaling a 23-bit float would give even indices only; the low bits must be uniform.
    low = np.bincount(pixel % 16, minlength=16)
    chi2 = ((low - draws / 16) ** 2 / (draws / 16)).sum()
    assert chi2 < 40  # 15 degrees of freedom: p < 1e-3 above 37.7
    per_image = np.bincount(pixel // (h * w), minlength=n)
    chi2 = ((per_image - draws / n) ** 2 / (draws / n)).sum()
    assert chi2 < 150  # 99 degrees of freedom: p < 1e-3 above 149
    # Pixels near the end of the range are reached too.
    assert np.any(pixel >= n * h * w - 64)
