"""Error-map sampling (Instant-NGP's): training pixels drawn in proportion to a running
estimate of the error in each tile of the training images, with the importance weight that
keeps the loss an unbiased estimate of the mean over every pixel.

The images are cut into tiles of ``tile`` x ``tile`` pixels (smaller at their right and bottom
edges). Tile t (A_t pixels of the P in all) holds e_t, a running estimate of its mean residual
per pixel, the root of a ray's squared error over its channels: the gradient a ray sends
grows with its residual, and drawing in proportion to the gradient's size is what lowers the
variance of the step most. A pixel is drawn by picking tile t with probability

    P(t) = (1 - a) A_t / P + a e_t A_t / S,    S = sum_s e_s A_s,

(a = ``share``) and a position uniformly inside it (so the ray's jitter inside its pixel comes
with it), so a pixel of tile t has probability p = P(t) / A_t, and its squared error enters
the loss with weight

    w_t = 1 / (P p) = 1 / ((1 - a) + a e_t P / S)  <=  1 / (1 - a):

the weighted mean over a batch estimates the mean over every pixel, whatever e. The uniform
part keeps every tile drawn (and its estimate fresh) and the weights bounded.

The estimates start equal (uniform drawing). Each step's rays add their residuals and counts
to their tiles (``record``, a scatter-add); every ``every`` steps (``refresh``) the tiles drawn
since move their estimate to a ``rate`` blend of the old one and the mean residual of their
rays, and the distribution (``mi.DiscreteDistribution``) is rebuilt.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..errors import InputError


class ErrorMap:
    """Running per-tile errors of ``n`` images of ``h`` x ``w`` pixels, and the pixels drawn by them."""

    def __init__(self, n: int, h: int, w: int, tile: int = 8, share: float = 0.5, every: int = 16,
                 rate: float = 0.5):
        if tile < 1 or not 0 <= share < 1 or every < 1 or not 0 < rate <= 1:
            raise InputError(f"error map: need tile >= 1, share in [0, 1), every >= 1 and rate in (0, 1] "
                             f"(got tile={tile}, share={share}, every={every}, rate={rate})")
        self.n, self.h, self.w, self.tile = n, h, w, tile
        self.share, self.every, self.rate = share, every, rate
        self.tiles_y, self.tiles_x = -(-h // tile), -(-w // tile)
        self.tiles = n * self.tiles_y * self.tiles_x
        self.pixels = n * h * w
        index = dr.arange(mi.UInt32, self.tiles)
        per_image = self.tiles_y * self.tiles_x
        rest = index % per_image
        self.image = index // per_image
        ty, tx = rest // self.tiles_x, rest % self.tiles_x
        self.origin = mi.Point2f(mi.Float(tx * tile), mi.Float(ty * tile))
        self.extent = mi.Vector2f(dr.minimum(tile, w - self.origin.x), dr.minimum(tile, h - self.origin.y))
        self.area = self.extent.x * self.extent.y
        self.estimate = dr.full(mi.Float, 1.0, self.tiles)
        self._clear()
        self.refresh()

    def _clear(self):
        self.sums = dr.zeros(mi.Float, self.tiles)
        self.counts = dr.zeros(mi.Float, self.tiles)

    def mass(self) -> "mi.Float":
        """P(t) of every tile (sums to 1)."""
        a = self.share
        weighted = self.estimate * self.area
        return (1.0 - a) * self.area * (1.0 / self.pixels) + a * weighted / dr.sum(weighted)

    def refresh(self) -> None:
        """Fold the residuals recorded since the last refresh into the estimates, and rebuild the
        distribution the pixels are drawn from."""
        drawn = self.counts > 0
        mean = self.sums / dr.maximum(self.counts, 1.0)
        self.estimate = dr.select(drawn, dr.lerp(self.estimate, mean, self.rate), self.estimate)
        self._clear()
        mass = self.mass()
        dr.eval(self.estimate, mass)
        self.distribution = mi.DiscreteDistribution(mass)

    def draw(self, rng):
        """(pixel (``mi.UInt32``, over all images as ``RayBatches`` counts them), image, the
        position in the image (``mi.Point2f``: the pixel's x, y plus its jitter in [0, 1)),
        tile, loss weight w_t) of one pixel per lane of ``rng``."""
        tile, p = self.distribution.sample_pmf(rng.next_float32())
        origin, extent = dr.gather(mi.Point2f, self.origin, tile), dr.gather(mi.Vector2f, self.extent, tile)
        pos = origin + extent * mi.Point2f(rng.next_float32(), rng.next_float32())
        # (x0 + u extent may round up to x0 + extent: the pixel is clamped into the tile)
        px = mi.UInt32(dr.minimum(dr.floor(pos.x), origin.x + extent.x - 1.0))
        py = mi.UInt32(dr.minimum(dr.floor(pos.y), origin.y + extent.y - 1.0))
        image = dr.gather(mi.UInt32, self.image, tile)
        weight = dr.gather(mi.Float, self.area, tile) / (self.pixels * p)
        return (image * self.h + py) * self.w + px, image, pos, tile, weight

    def record(self, step: int, tile, squared_error) -> None:
        """Add rays' squared errors (per channel, averaged over channels: ``mi.Float`` per ray)
        to their tiles, and refresh every ``every`` steps."""
        dr.scatter_add(self.sums, dr.safe_sqrt(squared_error), tile)
        dr.scatter_add(self.counts, 1.0, tile)
        if (step + 1) % self.every == 0:
            self.refresh()
        else:
            dr.schedule(self.sums, self.counts)
