"""Training rays: a step's pixels drawn from every training image, uniformly or by an error
map (``errormap``), the rays through them and their target colours."""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from ..data import Split
from ..data import cameras
from . import smoothness
from .errormap import ErrorMap


def draw_pixels(rng, pixels: int):
    """Uniform pixel indices in [0, pixels) (``mi.UInt32``, one per lane of ``rng``).

    An integer draw: a float32 in [0, 1) has 23 random bits, so scaling one would reach
    only every other pixel of a split of more than 2^23 pixels (100 views of 400x400).
    """
    return rng.next_uint32_bounded(pixels)


@dataclass
class Batch:
    """A step's rays: origins ``o``, unit directions ``d`` (``mi.Vector3f``, (R,)), target rgb,
    the jitter seed of the march (width 1), the background (``mi.Color3f`` of width 1, the
    split's, or R, random), the training image of each ray (``mi.UInt32``); with an error map
    also each ray's tile and loss weight (``mi.UInt32``, ``mi.Float`` (R,)), else None."""
    o: object
    d: object
    target: object
    seed: object
    background: object
    image: object
    tile: object = None
    weight: object = None
    stencil_weight: object = None   # (P,) with stencils (``smoothness``), their weights
    depth_scale: object = None      # (5 P,) with stencils, their rays' d . f


class RayBatches:
    """Draws random training rays (and their target colours) from a split held in memory.

    With ``random_background`` and images that have transparent pixels, every ray gets
    its own uniformly random background colour, and its target is the pixel composited
    over that colour (Instant-NGP trains so): over one fixed colour, a haze of that colour
    in empty space would cost nothing, and would keep empty cells of the grid occupied.

    With ``error_map`` > 0 a share ``error_map`` of the pixels is drawn by an ``ErrorMap`` of
    the split's images (``self.error_map``; else None), each ray with its tile and loss weight;
    else uniformly over every pixel of every image.
    """

    def __init__(self, split: Split, seed: int = 0, random_background: bool = False, error_map: float = 0.0):
        self.n, self.h, self.w = split.images.shape[:3]
        self.seed = seed
        self.intrinsics = cameras.flatten_intrinsics(split.intrinsics)
        self.distorted = split.distorted
        self.pixels = self.n * self.h * self.w
        self.colors = mi.Float(split.images.reshape(-1))
        self.background = mi.Color3f(split.background)
        self.random_background = bool(random_background) and bool(np.any(split.alpha < 1.0))
        self.transparency = mi.Float((1.0 - split.alpha).reshape(-1)) if self.random_background else None
        self.poses = cameras.flatten_poses(split.field_poses)
        self._split_alpha, self._alpha = split.alpha, None   # the latter made once stencils are drawn
        self.error_map = ErrorMap(self.n, self.h, self.w, share=error_map) if error_map else None

    def draw(self, step: int, rays: int, stencils: int = 0) -> Batch:
        """The ``Batch`` of ``rays`` rays for ``step``; with ``stencils`` P > 0 its first 5 P rays
        are P stencils of ``smoothness`` (their weights and depth scales in the batch), drawn
        uniformly (the error map, where drawing, draws none: ``TrainConfig`` refuses both)."""
        seed = dr.opaque(mi.UInt32, (step * 0x9E3779B1 + self.seed) & 0xFFFFFFFF)
        free = rays - 5 * stencils
        rng = mi.PCG32(size=free, initstate=mi.UInt64(dr.arange(mi.UInt32, free)), initseq=mi.UInt64(seed))
        tile = weight = None
        if self.error_map is not None:
            pixel, image, pos, tile, weight = self.error_map.draw(rng)
        else:
            pixel = draw_pixels(rng, self.pixels)
            image = pixel // (self.h * self.w)
            rest = pixel - image * (self.h * self.w)
            py, px = rest // self.w, rest % self.w
            pos = mi.Point2f(mi.Float(px) + rng.next_float32(), mi.Float(py) + rng.next_float32())
        if stencils:
            s_rng = mi.PCG32(size=stencils, initstate=mi.UInt64(dr.arange(mi.UInt32, stencils) + free),
                             initseq=mi.UInt64(seed))
            s_pixel, s_image, s_pos = smoothness.draw(s_rng, self.n, self.h, self.w)
            pixel, image = dr.concat([s_pixel, pixel]), dr.concat([s_image, image])
            pos = mi.Point2f(dr.concat([s_pos.x, pos.x]), dr.concat([s_pos.y, pos.y]))
        o, d = cameras.rays(self.poses, self.intrinsics, image, pos, self.distorted)
        target = dr.gather(mi.Color3f, self.colors, pixel)
        background = self.background
        if self.random_background:
            b_rng = rng if not stencils else mi.PCG32(size=rays, initstate=mi.UInt64(dr.arange(mi.UInt32, rays)),
                                                      initseq=mi.UInt64(seed + 1))
            background = mi.Color3f(b_rng.next_float32(), b_rng.next_float32(), b_rng.next_float32())
            target += dr.gather(mi.Float, self.transparency, pixel) * (background - self.background)
        batch = Batch(o, d, target, seed, background, image, tile, weight)
        if stencils:
            if self._alpha is None:
                self._alpha = mi.Float(self._split_alpha.reshape(-1).astype(np.float32))
            batch.stencil_weight = smoothness.weights(self.colors, self._alpha, pixel, stencils)
            first = dr.arange(mi.UInt32, 5 * stencils)
            batch.depth_scale = smoothness.forward_scale(self.poses, dr.gather(mi.UInt32, image, first),
                                                         dr.gather(mi.Vector3f, d, first))
        return batch
