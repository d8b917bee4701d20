"""An occupancy grid over the scene box: where the field has content, and where it has none.

As in Instant-NGP, a grid of G^3 cells over [-bound, bound]^3 keeps a running estimate
of the largest density in each cell: every ``update`` evaluates the field's density at
one random point per cell and sets

    estimate = max(decay * estimate, sigma)
    occupied = estimate > clip(mean estimate, 0.05 threshold, threshold)

Rays then evaluate the field only at samples in occupied cells (``volume.render_rays``).
With ``contract`` the grid covers all of space: its cells are laid over the cube
[-2 bound, 2 bound]^3 of ``contraction.warp`` (the box [-bound, bound]^3 is its inner half,
with cells of world size; beyond it, cells grow with distance), as the contracted field's.
Its estimates are then densities per unit of the warped space, sigma m^2 / r^2 beyond the
box (m = ||x||_inf; m^2 / r^2 world units per warped one, along the radius): the march's
bins there are ~ds warped units long, so the threshold still bounds one bin's opacity, where a
density per world unit would cull the far content that a small density makes opaque.
A cell whose density at the sampled point exceeds the threshold is never culled (the
maximum keeps it, whatever the decay). ``threshold`` is a density (per scene unit): at
1.0 a step of 0.01 units through an unoccupied cell would have had opacity below 1%.

After the first ``FULL_UPDATES`` updates, an update evaluates the field only in the cells
that are occupied or next to an occupied one (content grows and flickers at its border:
nearly all of the culled cells that a full update would occupy again lie there)
and in a random ``empty_check`` fraction of the others (Instant-NGP, too, samples occupied
cells and some random ones): the rest contribute sigma = 0, i.e. their estimate only
decays. A far empty cell is checked every ~1 / empty_check updates, which is how content
away from any other comes back; the update's cost follows the content, not the grid.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

from ..data import cameras
from ..errors import InputError
from ..fields import contraction
from .march import padded_indices


MIN_THRESHOLD_FRACTION = 0.05
# Per update (every 16 training steps): a cell that emptied falls from a density of 1 to
# 0.01 in 20 updates (~330 steps). Instant-NGP's 0.95 takes 90 updates, most of a
# 2-minute run here, during which the emptied cells are still sampled.
DEFAULT_DECAY = 0.8
# Fraction of the empty cells an update evaluates (each is checked every ~8 updates), once
# FULL_UPDATES updates have checked every cell (as Instant-NGP does over its first 256
# steps): while the field is young, unchecked cells would only decay, lowering the mean
# estimate that caps the threshold, and more cells would stay occupied (more samples per ray
# early in training).
DEFAULT_EMPTY_CHECK = 0.125
FULL_UPDATES = 16
# A contracted grid's resolution is a multiple of this: its inner box is the middle half of the
# cells along each axis, in whole blocks of the march's leaps (``march.BLOCK`` = 4).
CONTRACTED_MULTIPLE = 16
# A pixel with less alpha than this shows background (``carve``): whatever lies along its
# ray contributes less than that to it.
BACKGROUND_ALPHA = 1e-3


class OccupancyGrid:
    def __init__(self, bound: float = 1.5, resolution: int = 64, threshold: float = 1.0,
                 decay: float = DEFAULT_DECAY, empty_check: float = DEFAULT_EMPTY_CHECK, contract: bool = False):
        if resolution < 1 or not bound > 0 or threshold < 0 or not 0 < decay <= 1 or not 0 < empty_check <= 1:
            raise InputError("occupancy grid: need resolution >= 1, bound > 0, threshold >= 0, 0 < decay <= 1, "
                             "0 < empty_check <= 1")
        if contract and resolution % CONTRACTED_MULTIPLE:
            raise InputError(f"occupancy grid: a contracted grid needs a resolution divisible by "
                             f"{CONTRACTED_MULTIPLE} (got {resolution})")
        self.contract = bool(contract)
        # Half size of the cube the cells cover, in the grid's (warped) coordinates.
        self.extent = 2.0 * float(bound) if contract else float(bound)
        self.bound, self.resolution, self.threshold, self.decay = float(bound), int(resolution), float(threshold), float(decay)
        self.empty_check = float(empty_check)
        self.estimate = dr.full(mi.Float, np.inf, resolution ** 3)  # unknown: occupied
        self.occupied = dr.full(mi.Bool, True, resolution ** 3)
        self.seen = dr.full(mi.Bool, True, resolution ** 3)   # by some training camera
        self.updates = 0

    def config(self) -> dict:
        return dict(bound=self.bound, resolution=self.resolution, threshold=self.threshold, decay=self.decay,
                    empty_check=self.empty_check, contract=self.contract)

    def warp(self, x):
        """World points ``mi.Point3f`` in the grid's coordinates (``contraction.warp`` where
        contracted, else as they are)."""
        return contraction.warp(x, self.bound) if self.contract else mi.Point3f(x)

    def stretch(self, x):
        """World length per grid length at points ``x`` along the radius: m^2 / r^2 beyond a
        contracted grid's inner box, else 1 (the estimates' unit, above)."""
        if not self.contract:
            return 1.0
        return dr.square(dr.maximum(contraction.norm_inf(mi.Vector3f(x)) / self.bound, 1.0))

    def unwarp(self, y):
        """The world points of grid coordinates ``y`` (``warp``'s inverse)."""
        return contraction.unwarp(y, self.bound) if self.contract else mi.Point3f(y)

    def cell_coords(self, x):
        """(integer cell coordinates ``mi.Vector3i``, clipped to the grid; inside-the-box
        ``mi.Bool``) of points ``mi.Point3f``."""
        g = self.resolution
        u = (mi.Vector3f(self.warp(x)) + self.extent) * (g / (2.0 * self.extent))
        inside = dr.all((u >= 0.0) & (u < g))
        return dr.clip(mi.Vector3i(dr.floor(u)), 0, g - 1), inside

    def index(self, c):
        """Flat index ``mi.UInt32`` of cell coordinates ``mi.Vector3i``: (z G + y) G + x."""
        g = self.resolution
        return mi.UInt32((c.z * g + c.y) * g + c.x)

    def cell(self, x):
        """(flat cell index ``mi.UInt32``, inside-the-box ``mi.Bool``) of points ``mi.Point3f``."""
        c, inside = self.cell_coords(x)
        return self.index(c), inside

    def update_every_n_steps(self, step: int, density_fn, n: int = 16, warmup: int = 4) -> bool:
        """At training step ``step``: ``update`` when it is due, every ``n`` steps from step
        ``warmup`` on (before it every cell stays occupied: a young field's densities say
        nothing yet), seeded by the step. Returns whether it updated."""
        if step < warmup or step % n:
            return False
        self.update(density_fn, seed=step)
        return True

    def lookup(self, x):
        """``mi.Bool``: the points lie inside the box, in occupied cells."""
        index, inside = self.cell(x)
        return inside & dr.gather(mi.Bool, self.occupied, index, inside)

    def carve(self, poses, intrinsics, width: int, height: int, alpha=None) -> int:
        """Empty, for good, every cell that the training images show cannot hold content.

        - Cells no camera sees (Instant-NGP culls them too): no training ray passes through
          them, so whatever density they start with would stay, and be rendered from new
          viewpoints. A cell counts as seen when one of its 8 corners projects into an image.
        - With ``alpha`` (N, H, W) in [0, 1], cells that some image shows background through
          (a visual hull, as space carving builds one): if every pixel the cell projects onto
          has alpha below ``BACKGROUND_ALPHA``, each ray through those pixels crossed the cell
          and met nothing, so the cell is empty. The test is conservative: the pixel rectangle
          that bounds the projected corners, which must lie in the image and in front of the
          camera, holds no foreground pixel (a summed-area table counts them).

        ``poses``: (N, 4, 4) OpenGL camera-to-world; ``intrinsics``: (N, 9) per view
        (``cameras.INTRINSICS``, distortion included), or one focal length in pixels for
        centred pinholes. Returns the number of cells that stay.
        """
        if np.ndim(intrinsics) == 0:
            intrinsics = cameras.pinhole(width, height, 2.0 * math.atan(0.5 * width / intrinsics), len(poses))
        g = self.resolution
        axis = np.linspace(-self.extent, self.extent, g + 1)
        corners = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)  # (x, y, z)
        if self.contract:
            corners = self.unwarp(mi.Point3f(*corners.T.astype(np.float32))).numpy().T.astype(np.float64)
        corner_seen = np.zeros(len(corners), bool)
        carved = np.zeros((g, g, g), bool)
        for k, c2w in enumerate(np.asarray(poses, np.float64)):
            px, py, z = cameras.project(intrinsics[k], c2w, corners, size=(width, height))
            with np.errstate(invalid="ignore"):
                corner_seen |= (z > 0) & (px >= 0) & (px <= width) & (py >= 0) & (py <= height)
            if alpha is not None:
                carved |= _shows_background(px, py, z, np.asarray(alpha[k]) >= BACKGROUND_ALPHA, g)
        # A cell is seen when one of its corners is (indexed (x, y, z)).
        cell = _over_corners(corner_seen.reshape(g + 1, g + 1, g + 1), np.logical_or) & ~carved
        seen = np.ascontiguousarray(cell.transpose(2, 1, 0)).reshape(-1)  # flat index (z * g + y) * g + x
        self.seen = mi.Bool(seen)
        self.estimate = dr.select(self.seen, self.estimate, 0.0)
        self.occupied &= self.seen
        dr.eval(self.seen, self.estimate, self.occupied)
        return int(seen.sum())

    def blocks(self, size: int):
        """``mi.Bool`` per block of size^3 cells (ceil(G / size)^3 blocks, flat index as the
        cells'): does it hold an occupied cell. The march leaps over empty blocks whole
        (Instant-NGP's coarser occupancy levels): a ray that crosses the box through empty
        space visits ~4x fewer places. Recomputed when ``occupied`` changed."""
        key = (self.occupied.index, size)
        if getattr(self, "_blocks", (None, None))[0] != key:
            g, n = self.resolution, -(-self.resolution // size)
            idx = dr.arange(mi.UInt32, g ** 3)
            x, y, z = idx % g // size, idx // g % g // size, idx // (g * g) // size
            blocks = dr.zeros(mi.UInt32, n ** 3)
            dr.scatter_reduce(dr.ReduceOp.Max, blocks, mi.UInt32(self.occupied), (z * n + y) * n + x)
            self._blocks = key, blocks > 0
            dr.eval(self._blocks[1])
        return self._blocks[1]

    def cell_points(self, seed: int):
        """One uniformly random point in every cell (``mi.Point3f`` of width G^3)."""
        g, n = self.resolution, self.resolution ** 3
        idx = dr.arange(mi.UInt32, n)
        rng = mi.PCG32(size=n, initstate=mi.UInt64(idx), initseq=mi.UInt64(dr.opaque(mi.UInt32, seed)))
        c = mi.Vector3f(mi.Float(idx % g), mi.Float((idx // g) % g), mi.Float(idx // (g * g)))
        u = c + mi.Vector3f(rng.next_float32(), rng.next_float32(), rng.next_float32())
        return self.unwarp(u * (2.0 * self.extent / g) - self.extent)

    def cells_to_check(self, seed: int):
        """``mi.Bool`` per cell: evaluated by the next update (the occupied cells and their
        neighbours, and each other seen cell with probability ``empty_check``)."""
        if self.updates < FULL_UPDATES:
            return dr.copy(self.seen)
        n = self.resolution ** 3
        rng = mi.PCG32(size=n, initstate=mi.UInt64(dr.arange(mi.UInt32, n)),
                       initseq=mi.UInt64(dr.opaque(mi.UInt32, (seed * 0x9E3779B1 + 1) & 0xFFFFFFFF)))
        return self.seen & (self.near(self.occupied) | (rng.next_float32() < self.empty_check))

    def near(self, mask):
        """``mi.Bool`` per cell: the cell or one of its 26 neighbours is set in ``mask``."""
        g = self.resolution
        idx = dr.arange(mi.UInt32, g ** 3)
        out = mi.Bool(mask)
        for coord, stride in ((idx % g, 1), ((idx // g) % g, g), (idx // (g * g), g * g)):
            # One axis at a time: three passes of +-1 make the 3x3x3 neighbourhood.
            out = (out | dr.gather(mi.Bool, out, idx - stride, coord > 0)
                   | dr.gather(mi.Bool, out, idx + stride, coord < g - 1))
            dr.eval(out)
        return out

    def update(self, density_fn, seed: int = 0, chunk: int = 1 << 18) -> None:
        """Refresh the cells of ``cells_to_check`` from ``density_fn(points) -> mi.Float``
        (no gradients); the others' estimates decay."""
        with dr.suspend_grad():
            points = self.cell_points(seed)
            sigma = dr.zeros(mi.Float, dr.width(points))
            # Padded to a few sizes: the number of cells to check changes every update.
            cells, valid, _ = padded_indices(self.cells_to_check(seed))
            size = dr.width(cells)
            for start in range(0, size, chunk):
                k = dr.arange(mi.UInt32, min(chunk, size - start)) + dr.opaque(mi.UInt32, start)
                idx = dr.gather(mi.UInt32, cells, k)
                ok = dr.gather(mi.Bool, valid, k)
                x = dr.gather(mi.Point3f, points, idx)
                dr.scatter(sigma, density_fn(x) * self.stretch(x), idx, ok)
                dr.eval(sigma)
            previous = dr.select(dr.isinf(self.estimate), 0.0, self.estimate)
            self.estimate = dr.select(self.seen, dr.maximum(previous * self.decay, sigma), 0.0)
            self.occupied = self.estimate > self._effective_threshold()
            dr.eval(self.estimate, self.occupied)
        self.updates += 1

    def _effective_threshold(self):
        # As in Instant-NGP, never above the mean estimate: a young field whose density
        # is still below the threshold everywhere must not be culled away entirely
        # (culled cells get no gradient and could never come back). But never below 5%
        # of the threshold either: in a scene with little or nothing in it the mean is
        # itself tiny, and half the (empty) cells would stay above it. (At 1%, cells that
        # cameras see only in part kept ~0.012 on the empty scene, a density that changes a
        # ray crossing one 64^3 cell of the +-1.5 box by 0.06%; at 5%, 0.2%.)
        # (Contracted: the mean over the inner box, whose densities are those of a bounded
        # grid; beyond it the estimates are stretched, m^2 / r^2, and would lift the mean.)
        mean = dr.mean(self.estimate) if not self.contract else \
            dr.sum(dr.select(self._inner(), self.estimate, 0.0)) / (self.resolution ** 3 / 8)
        return dr.clip(mean, MIN_THRESHOLD_FRACTION * self.threshold, self.threshold)

    def _inner(self):
        """``mi.Bool`` per cell: it lies in a contracted grid's inner box (the middle half of
        the cells along each axis)."""
        g = self.resolution
        idx = dr.arange(mi.UInt32, g ** 3)
        c = mi.Vector3u(idx % g, idx // g % g, idx // (g * g))
        return dr.all(c >= g // 4) & dr.all(c < 3 * g // 4)

    def occupied_fraction(self) -> float:
        return float(dr.mean(mi.Float(self.occupied)).numpy().reshape(-1)[0])

    def arrays(self) -> dict:
        return {"estimate": self.estimate.numpy().copy(), "seen": self.seen.numpy().copy(),
                "updates": np.array([self.updates], np.int64)}

    @classmethod
    def from_arrays(cls, config: dict, arrays: dict) -> "OccupancyGrid":
        grid = cls(**config)
        estimate = np.asarray(arrays["estimate"], np.float32).reshape(-1)
        if estimate.size != grid.resolution ** 3:
            raise InputError(f"occupancy grid has {estimate.size} cells, expected {grid.resolution ** 3}")
        grid.estimate = mi.Float(estimate)
        if "seen" in arrays:
            seen = np.asarray(arrays["seen"], bool).reshape(-1)
            if seen.size != estimate.size:
                raise InputError(f"occupancy grid has {seen.size} seen flags, expected {estimate.size}")
            grid.seen = mi.Bool(seen)
        grid.occupied = grid.seen & (grid.estimate > grid._effective_threshold())
        grid.updates = int(np.asarray(arrays.get("updates", [1])).reshape(-1)[0])
        return grid


def _over_corners(a, op):
    """``op`` (a binary NumPy ufunc) over the 8 corners of every cell of a (g+1)^3 lattice
    of values: (g, g, g), one axis at a time."""
    a = op(a[:-1], a[1:])
    a = op(a[:, :-1], a[:, 1:])
    return op(a[:, :, :-1], a[:, :, 1:])


def _shows_background(px, py, z, foreground, g: int):
    """(g, g, g) bool indexed (x, y, z): cells whose projected corners (px, py, depth z of
    the (g+1)^3 lattice, flattened (x, y, z)) lie in front of the camera and bound a pixel
    rectangle inside the image without a ``foreground`` pixel ((H, W) bool)."""
    h, w = foreground.shape
    # Summed-area table: sat[y, x] = foreground pixels in rows < y, columns < x.
    sat = np.zeros((h + 1, w + 1), np.int32)
    sat[1:, 1:] = np.cumsum(np.cumsum(foreground, 0, dtype=np.int32), 1, dtype=np.int32)
    shape = (g + 1, g + 1, g + 1)
    # (Clipped first: a point near the camera plane projects beyond float32's range.)
    px, py = (np.clip(a, -1e9, 1e9).astype(np.float32).reshape(shape) for a in (px, py))
    front = _over_corners(z.reshape(shape), np.minimum) > 0
    with np.errstate(invalid="ignore"):
        lo_x, hi_x = _over_corners(px, np.minimum), _over_corners(px, np.maximum)
        lo_y, hi_y = _over_corners(py, np.minimum), _over_corners(py, np.maximum)
        inside = front & (lo_x >= 0) & (hi_x <= w) & (lo_y >= 0) & (hi_y <= h)
    # Pixel columns floor(lo_x) .. ceil(hi_x) - 1 (and rows alike) cover the rectangle.
    x0 = np.floor(lo_x[inside]).astype(np.int64)
    x1 = np.minimum(np.maximum(np.ceil(hi_x[inside]).astype(np.int64), x0 + 1), w)
    y0 = np.floor(lo_y[inside]).astype(np.int64)
    y1 = np.minimum(np.maximum(np.ceil(hi_y[inside]).astype(np.int64), y0 + 1), h)
    out = np.zeros((g, g, g), bool)
    out[inside] = (sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0]) == 0
    return out

