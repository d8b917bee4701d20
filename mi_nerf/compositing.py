"""Alpha compositing of samples along rays (volume rendering quadrature).

For the S samples of a ray with densities sigma_i >= 0, intervals delta_i and colours c_i:

    alpha_i = 1 - exp(-sigma_i delta_i)
    T_i     = prod_{j<i} (1 - alpha_j) = exp(-sum_{j<i} sigma_j delta_j)
    w_i     = T_i alpha_i
    C       = sum_i w_i c_i + (1 - sum_i w_i) c_background
    depth   = sum_i w_i t_i,   opacity = sum_i w_i = 1 - T_S

Transmittance comes from an exclusive per-ray prefix sum of the optical depths, which is
exact for zero densities, gives T = 0 exactly behind an opaque wall, and has no 0 * inf:
densities are clamped to ``MAX_DENSITY`` so sigma * delta stays finite.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

MAX_DENSITY = 1e12  # per scene unit; exp(-1e12 * delta) is 0 for any delta above ~1e-10


@dataclass
class Composited:
    rgb: "mi.Color3f"      # (R,)
    depth: "mi.Float"      # (R,) expected distance along the ray (0 where nothing is hit)
    opacity: "mi.Float"    # (R,) in [0, 1]
    weights: "mi.Float"    # (R*S,) w_i
    evaluated: int = 0     # field evaluations it took (set by volume.render_rays)


def weights(sigma, delta, per_ray: int) -> "mi.Float":
    """w_i = T_i (1 - exp(-sigma_i delta_i)) for samples laid out ray-major."""
    tau = dr.minimum(dr.maximum(sigma, 0.0), MAX_DENSITY) * delta
    transmittance = dr.exp(-dr.block_prefix_sum(tau, per_ray))
    return transmittance * (1.0 - dr.exp(-tau))


def composite(sigma, rgb, t, delta, per_ray: int, background) -> Composited:
    """Composite per-sample (sigma, rgb) into per-ray colour, depth and opacity.

    Args: sigma, t, delta ``mi.Float`` (R*S,); rgb ``mi.Color3f`` (R*S,); background
    ``mi.Color3f`` of width 1 or R.
    """
    w = weights(sigma, delta, per_ray)
    opacity = dr.block_sum(w, per_ray)
    color = mi.Color3f(*(dr.block_sum(w * rgb[k], per_ray) for k in range(3)))
    depth = dr.block_sum(w * t, per_ray)
    return Composited(rgb=color + (1.0 - opacity) * background, depth=depth, opacity=opacity, weights=w)
