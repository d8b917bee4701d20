"""Where the march's bins lie along each ray: evenly in distance, or, through a contracted
grid, evenly in distance inside the inner box and evenly in disparity beyond it.

Bins are evenly spaced in a march coordinate s, of width ds = (far - near) / steps from
``near``; bin k holds s in [near + k ds, near + (k + 1) ds) and its sample sits at s = near +
(k + u) ds (u = 1/2, or a jitter), at distance t(s) with interval delta = t(s_k+1) - t(s_k)
(the bin's edges).

- A bounded grid: t = s, over the bins that meet the grid's box (delta = ds).
- A contracted grid (``occupancy.OccupancyGrid.contract``, inner half-size r): t = s up to
  t_lin, the ray's exit from the inner box (for a ray that misses it, its closest approach to
  the centre, and at least near); beyond, with R0 = ||x(t_lin)||_inf >= r,

      t = t_lin + R0 sigma / (1 - sigma),   sigma = (s - t_lin) R0 / r^2  in [0, 1),

  so that 1 / (t - t_lin + R0), a disparity, falls evenly from 1 / R0 to 0: the warped
  space's radial rate r^2 / m^2 (``fields.contraction``) times ds, for a ray moving away from
  the centre. The bins run on to sigma -> 1 (t -> infinity): r^2 / (R0 ds) more bins, at most
  r / ds, where the bounded march would take one per ds to the far end of a box.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..fields.contraction import EDGE, norm_inf

# The contracted march's jitter stream gives each ray this many times ``steps`` entries
# (it may take more bins than ``steps``: a collision only correlates two jitters).
CONTRACTED_STRIDE = 4


def box_interval(origin, direction, bound: float):
    """(t_enter, t_exit) of rays with the box [-bound, bound]^3; t_enter > t_exit: a miss.

    Slab method; axis-parallel rays (a zero direction component) give +-inf slabs,
    which min/max handle (a ray exactly on a slab plane counts as inside).
    """
    inv = dr.rcp(mi.Vector3f(direction))
    a = (-bound - mi.Vector3f(origin)) * inv
    b = (bound - mi.Vector3f(origin)) * inv
    lo = dr.select(dr.isnan(a), -dr.inf, dr.minimum(a, b))
    hi = dr.select(dr.isnan(b), dr.inf, dr.maximum(a, b))
    return dr.max(lo), dr.min(hi)


class Spacing:
    """The bins of rays ``origin`` / unit ``direction`` (R,) through ``grid`` (the module's
    rule; ``steps`` bins of ds = (far - near) / steps over [near, far] where bounded)."""

    def __init__(self, grid, origin, direction, near: float, far: float, steps: int):
        self.near, self.ds, self.steps = float(near), (far - near) / steps, int(steps)
        self.contract = grid.contract
        self.stride = steps * (CONTRACTED_STRIDE if self.contract else 1)
        if self.contract:
            r = grid.bound
            o, d = mi.Point3f(origin), mi.Vector3f(direction)
            t_in, t_out = box_interval(o, d, r)
            hits = (t_in <= t_out) & (t_out > near)
            self.t_lin = dr.maximum(near, dr.select(hits, t_out, -dr.dot(mi.Vector3f(o), d)))
            self.r0 = dr.maximum(r, norm_inf(o + d * self.t_lin))
            self.rate = self.r0 / (r * r)  # d sigma / ds

    def t(self, s):
        """Distance ``mi.Float`` of march coordinates ``s`` (finite: sigma < 1 - EDGE)."""
        if not self.contract:
            return s
        sigma = dr.minimum((s - self.t_lin) * self.rate, 1.0 - EDGE)
        return dr.select(s <= self.t_lin, s, self.t_lin + self.r0 * sigma / (1.0 - sigma))

    def s(self, t):
        """March coordinate ``mi.Float`` of distances ``t`` (``t``'s inverse; t = inf gives
        the end of the bins)."""
        if not self.contract:
            return t
        beyond = dr.maximum(t - self.t_lin, 0.0)
        sigma = dr.select(dr.isinf(t), 1.0, beyond / (beyond + self.r0))
        return dr.select(t <= self.t_lin, t, self.t_lin + sigma / self.rate)

    def sample(self, k, u):
        """(t, delta) ``mi.Float`` of the sample of bin ``k`` (``mi.UInt32``) at fraction ``u``."""
        s = self.near + (mi.Float(k) + u) * self.ds
        if not self.contract:
            return s, mi.Float(self.ds)
        lo = self.near + mi.Float(k) * self.ds
        return self.t(s), self.t(lo + self.ds) - self.t(lo)

    def bin_of(self, t):
        """Bin coordinate ``mi.Float`` (s - near) / ds of distances ``t`` (``floor`` gives the bin)."""
        return (self.s(t) - self.near) / self.ds

    def bins(self, t_in, t_out):
        """(first, last) ``mi.UInt32``: the bins [first, last) that meet [t_in, t_out]
        (bounded: within the ``steps`` bins; contracted: to the end of the bins);
        first == last where t_in > t_out."""
        end = float(self.steps) if not self.contract else dr.ceil(self.bin_of(mi.Float(dr.inf)))
        lo = dr.clip(dr.floor(self.bin_of(t_in)), 0.0, end)
        hi = dr.clip(dr.ceil(self.bin_of(t_out)), 0.0, end)
        first = mi.UInt32(lo)
        return first, dr.select(t_in <= t_out, mi.UInt32(dr.maximum(hi, lo)), first)


def coordinates(grid, origin, direction, samples, near: float, far: float, steps: int):
    """(u, du) ``mi.Float`` per packed sample (``march.PackedSamples`` of rays ``origin`` /
    ``direction``): where the distortion loss measures it. Through a contracted grid the
    sample's march coordinate s and its bin's width ds (finite where t and delta run to
    infinity); else its distance t and interval delta."""
    if not grid.contract:
        return samples.t, samples.delta
    sp = Spacing(grid, dr.gather(mi.Point3f, origin, samples.ray), dr.gather(mi.Vector3f, direction, samples.ray),
                 near, far, steps)
    return sp.s(samples.t), dr.select(samples.valid, mi.Float(sp.ds), 0.0)
