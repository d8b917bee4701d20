"""sRGB and linear radiance on Dr.Jit arrays (``data.images`` has the same on NumPy arrays).

The field is trained on sRGB images and composited in sRGB; Mitsuba's films hold linear
radiance. Neither conversion clips at 1: an HDR environment seen through the field
(converted to sRGB and back) keeps its radiance; the field's own colours are sigmoids,
within [0, 1].
"""
from __future__ import annotations

import drjit as dr


def srgb_to_linear(c):
    c = dr.maximum(c, 0.0)
    return dr.select(c <= 0.04045, c * (1.0 / 12.92), dr.power((c + 0.055) * (1.0 / 1.055), 2.4))


def linear_to_srgb(c):
    c = dr.maximum(c, 0.0)
    return dr.select(c <= 0.0031308, c * 12.92, 1.055 * dr.power(c, 1.0 / 2.4) - 0.055)


def luminance(c):
    """Rec. 709 luminance of linear RGB ``c``: a Dr.Jit colour, or a NumPy array with the
    channels first."""
    return 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
