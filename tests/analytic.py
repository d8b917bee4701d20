"""Fields and references with closed forms, shared by the tests: a slab, a ball, a field
constant per grid cell, packed samples from counts, and a float64 numpy compositing
reference."""
import drjit as dr
import mitsuba as mi
import numpy as np

from mi_nerf import fields
from mi_nerf.render import march

# The grid the cell field is constant on: G^3 cells over [-BOUND, BOUND]^3.
G, BOUND = 16, 1.5
CELL = 2 * BOUND / G


def numpy_composite(sigma, rgb, t, delta, bg):
    """Float64 reference: sigma, t, delta (R, S); rgb (R, S, 3)."""
    tau = sigma * delta
    trans = np.exp(-np.concatenate([np.zeros((len(tau), 1)), np.cumsum(tau, 1)[:, :-1]], 1))
    w = trans * (1 - np.exp(-tau))
    return (w[..., None] * rgb).sum(1) + (1 - w.sum(1))[:, None] * bg, (w * t).sum(1), w.sum(1)


class Slab(fields.Field):
    """Density ``sigma`` for a <= x < b (along any ray), colour constant: a closed-form field."""
    kind = "slab"

    def __init__(self, sigma, a, b, color=(0.2, 0.5, 0.8)):
        super().__init__()
        self.sigma, self.a, self.b, self.color = sigma, a, b, color

    def __call__(self, x, d):
        inside = (x.x >= self.a) & (x.x < self.b)
        return dr.select(inside, mi.Float(self.sigma), 0.0), mi.Color3f(self.color) + 0 * x.x


class Ball(fields.Field):
    """A homogeneous ball: density ``sigma`` inside, zero outside, one sRGB colour."""
    kind = "ball"

    def __init__(self, centre=(0.0, 0.0, 0.0), radius=0.6, sigma=50.0, rgb=(0.9, 0.3, 0.1)):
        super().__init__()
        self.centre, self.radius, self.sigma, self.rgb = centre, radius, sigma, rgb

    def density(self, x):
        inside = dr.squared_norm(mi.Vector3f(x) - mi.Vector3f(self.centre)) < self.radius ** 2
        return dr.select(inside, self.sigma, 0.0)

    def __call__(self, x, d):
        return self.density(x), mi.Color3f(self.rgb) + dr.zeros(mi.Color3f, dr.width(x))


class CellField(fields.Field):
    """Density constant within each grid cell (values given per cell); colour from position."""
    kind = "cells"

    def __init__(self, per_cell: np.ndarray):
        super().__init__()
        self.per_cell = mi.Float(per_cell.astype(np.float32))

    def density(self, x):
        u = (mi.Vector3f(x) + BOUND) / CELL
        inside = dr.all((u >= 0) & (u < G))
        c = mi.Vector3u(dr.clip(mi.Vector3i(dr.floor(u)), 0, G - 1))
        return dr.gather(mi.Float, self.per_cell, (c.z * G + c.y) * G + c.x, inside)

    def __call__(self, x, d):
        p = mi.Vector3f(x)
        return self.density(x), mi.Color3f(0.5 + 0.3 * dr.sin(3 * p.x), 0.5 + 0.3 * dr.cos(2 * p.y), 0.4 + 0 * p.z)


def random_rays(rng, n=400, radius=4.0):
    eye = rng.normal(size=(n, 3))
    eye = radius * eye / np.linalg.norm(eye, axis=1, keepdims=True)
    target = rng.uniform(-0.8, 0.8, (n, 3))
    d = target - eye
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return mi.Point3f(eye.T.astype(np.float32)), mi.Vector3f(d.T.astype(np.float32))


def packed(counts, t, delta):
    """PackedSamples of rays with ``counts`` samples at (flat) t and delta."""
    counts = np.asarray(counts, np.uint32)
    n = int(counts.sum())
    offset = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.uint32)
    return march.PackedSamples(t=mi.Float(t), delta=mi.Float(delta), ray=mi.UInt32(np.repeat(np.arange(len(counts)), counts)),
                               valid=dr.full(mi.Bool, True, n), offset=mi.UInt32(offset),
                               count=mi.UInt32(counts), total=n)


class SoftBall(fields.Field):
    """A ball whose density rises smoothly through its surface, as a trained field's does:
    sigma(r) = ``sigma`` / (1 + exp((r - radius) / ``width``)), one sRGB colour."""
    kind = "softball"

    def __init__(self, centre=(0.0, 0.0, 0.0), radius=0.6, sigma=200.0, width=0.015, rgb=(0.9, 0.3, 0.1)):
        super().__init__()
        self.centre, self.radius, self.sigma, self.width, self.rgb = centre, radius, sigma, width, rgb

    def density(self, x):
        r = dr.norm(mi.Vector3f(x) - mi.Vector3f(self.centre))
        return self.sigma * dr.rcp(1.0 + dr.exp(dr.minimum((r - self.radius) / self.width, 80.0)))

    def __call__(self, x, d):
        return self.density(x), mi.Color3f(self.rgb) + dr.zeros(mi.Color3f, dr.width(x))
