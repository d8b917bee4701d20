"""Scene contraction: all of space mapped into a finite cube, for scenes that reach the horizon.

Mip-NeRF 360's contraction with the L-infinity norm (as nerfstudio's for grids, which then
fill the whole cube): with inner half-size r and m = ||x||_inf,

    warp(x) = x                          where m <= r (the inner box, kept as it is)
    warp(x) = (2 - r / m) (r / m) x      beyond it

so that the inner box [-r, r]^3 stays and everything outside it, out to infinity, fills the
shell between it and the cube [-2r, 2r]^3 (a point at distance m lands at ||warp(x)||_inf =
r (2 - r / m)). The map is continuous, monotone along every ray from the origin, and its
radial rate r^2 / m^2 is the disparity's: equal steps in the warped space are equal steps in
1 / distance, which is how far content is resolved (the farther, the coarser). Its inverse,
for y with n = ||y||_inf: y where n <= r, else y r / (n (2 - n / r)).

The hash field and the occupancy grid of a contracted run are laid over the warped cube.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

# The warped radius is kept below 2r by this fraction of r: ``unwarp`` of the cube's face
# would be a point at infinity; of 2r - 1e-4 r, one at 1e4 r.
EDGE = 1e-4


def norm_inf(x):
    """||x||_inf of ``mi.Vector3f`` / ``mi.Point3f`` points: ``mi.Float``."""
    return dr.maximum(dr.maximum(dr.abs(x.x), dr.abs(x.y)), dr.abs(x.z))


def warp(x, r: float):
    """``mi.Point3f`` in [-2r, 2r]^3: points ``x`` (world, any distance) contracted about the
    origin with inner half-size ``r`` (the module's map; differentiable)."""
    x = mi.Point3f(x)
    m = norm_inf(x)
    q = r / dr.maximum(m, r)  # 1 inside the inner box
    return x * ((2.0 - q) * q)


def unwarp(y, r: float):
    """``mi.Point3f``: the world points whose ``warp`` is ``y`` (in [-2r, 2r]^3; the warped
    radius is clipped to (2 - EDGE) r, so the result is finite)."""
    y = mi.Point3f(y)
    n = norm_inf(y)
    n_c = dr.clip(n, r, (2.0 - EDGE) * r)
    scale = dr.select(n > r, r / (n_c * (2.0 - n_c / r)), 1.0)
    return y * (scale * dr.select(n > n_c, n_c / n, 1.0))
