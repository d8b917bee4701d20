"""An occupancy grid over the scene box: where the field has content, and where it has none.

As in Instant-NGP, a grid of G^3 cells over [-bound, bound]^3 keeps a running estimate
of the largest density in each cell: every ``update`` evaluates the field's density at
one random point per cell and sets

    estimate = max(decay * estimate, sigma),   occupied = estimate > min(threshold, mean estimate)

Rays then evaluate the field only at samples in occupied cells (``volume.render_rays``).
A cell whose density at the sampled point exceeds the threshold is never culled (the
maximum keeps it, whatever the decay). ``threshold`` is a density (per scene unit): at
1.0 a step of 0.01 units through an unoccupied cell would have had opacity below 1%.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


class OccupancyGrid:
    def __init__(self, bound: float = 1.5, resolution: int = 64, threshold: float = 1.0,
                 decay: float = 0.95):
        if resolution < 1 or not bound > 0 or threshold < 0 or not 0 < decay <= 1:
            raise ValueError("occupancy grid: need resolution >= 1, bound > 0, threshold >= 0, 0 < decay <= 1")
        self.bound, self.resolution, self.threshold, self.decay = float(bound), int(resolution), float(threshold), float(decay)
        self.estimate = dr.full(mi.Float, np.inf, resolution ** 3)  # unknown: occupied
        self.occupied = dr.full(mi.Bool, True, resolution ** 3)
        self.updates = 0

    def config(self) -> dict:
        return dict(bound=self.bound, resolution=self.resolution, threshold=self.threshold, decay=self.decay)

    def cell(self, x):
        """(flat cell index ``mi.UInt32``, inside-the-box ``mi.Bool``) of points ``mi.Point3f``."""
        g = self.resolution
        u = (mi.Vector3f(x) + self.bound) * (g / (2.0 * self.bound))
        inside = dr.all((u >= 0.0) & (u < g))
        c = mi.Vector3u(dr.clip(mi.Vector3i(dr.floor(u)), 0, g - 1))
        return (c.z * g + c.y) * g + c.x, inside

    def lookup(self, x):
        """``mi.Bool``: the points lie inside the box, in occupied cells."""
        index, inside = self.cell(x)
        return inside & dr.gather(mi.Bool, self.occupied, index, inside)

    def cell_points(self, seed: int):
        """One uniformly random point in every cell (``mi.Point3f`` of width G^3)."""
        g, n = self.resolution, self.resolution ** 3
        idx = dr.arange(mi.UInt32, n)
        rng = mi.PCG32(size=n, initstate=mi.UInt64(idx), initseq=mi.UInt64(dr.opaque(mi.UInt32, seed)))
        c = mi.Vector3f(mi.Float(idx % g), mi.Float((idx // g) % g), mi.Float(idx // (g * g)))
        u = c + mi.Vector3f(rng.next_float32(), rng.next_float32(), rng.next_float32())
        return mi.Point3f(u * (2.0 * self.bound / g) - self.bound)

    def update(self, density_fn, seed: int = 0, chunk: int = 1 << 18) -> None:
        """Refresh every cell from ``density_fn(points) -> mi.Float`` (no gradients)."""
        with dr.suspend_grad():
            points = self.cell_points(seed)
            n = dr.width(points)
            sigma = dr.zeros(mi.Float, n)
            for start in range(0, n, chunk):
                idx = dr.arange(mi.UInt32, min(chunk, n - start)) + dr.opaque(mi.UInt32, start)
                dr.scatter(sigma, density_fn(dr.gather(mi.Point3f, points, idx)), idx)
                dr.eval(sigma)
            previous = dr.select(dr.isinf(self.estimate), 0.0, self.estimate)
            self.estimate = dr.maximum(previous * self.decay, sigma)
            self.occupied = self.estimate > self._effective_threshold()
            dr.eval(self.estimate, self.occupied)
        self.updates += 1

    def _effective_threshold(self):
        # As in Instant-NGP, never above the mean estimate: a young field whose density
        # is still below the threshold everywhere must not be culled away entirely
        # (culled cells get no gradient and could never come back).
        return dr.minimum(self.threshold, dr.mean(self.estimate))

    def occupied_fraction(self) -> float:
        return float(dr.mean(mi.Float(self.occupied)).numpy().reshape(-1)[0])

    def arrays(self) -> dict:
        return {"estimate": self.estimate.numpy().copy()}

    @classmethod
    def from_arrays(cls, config: dict, arrays: dict) -> "OccupancyGrid":
        grid = cls(**config)
        estimate = np.asarray(arrays["estimate"], np.float32).reshape(-1)
        if estimate.size != grid.resolution ** 3:
            raise ValueError(f"occupancy grid has {estimate.size} cells, expected {grid.resolution ** 3}")
        grid.estimate = mi.Float(estimate)
        grid.occupied = grid.estimate > grid._effective_threshold()
        grid.updates = 1
        return grid

