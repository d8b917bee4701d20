"""Samples along rays: stratified samples in uniform bins between near and far.

Layout: R rays with S samples each are stored ray-major, sample s of ray r at index
r * S + s, so that per-ray sums are ``dr.block_sum(value, S)``. Each sample stands for
its bin [t0, t1] of width (far - near) / S; its position t lies in the bin: jittered
uniformly in training (the report's "uniform sampling with random noise"), at the bin
centre otherwise. Using the bin width as the sample's interval (rather than the distance
to the next sample) gives the last sample a finite interval that ends at ``far``.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi


@dataclass
class Samples:
    t: "mi.Float"        # (R*S,) distance along the ray of each sample
    delta: "mi.Float"    # (R*S,) length of each sample's interval
    ray: "mi.UInt32"     # (R*S,) index of the ray each sample belongs to
    per_ray: int         # S


def uniform_jitter(count: int, seed, offset=0) -> "mi.Float":
    """``count`` uniform numbers in [0, 1): element k is ``jitter(seed, offset + k)``."""
    return jitter(seed, dr.arange(mi.UInt32, count) + offset)


def jitter(seed, index) -> "mi.Float":
    """A uniform number in [0, 1) for each ``index`` (``mi.UInt32``) of stream ``seed``.

    A stateless hash (TEA, 4 rounds), so that the dense sampler and the grid marcher,
    which visits a ray's bins in a loop, draw the same number for the same sample.
    ``seed`` and ``index`` may be ints or opaque ``mi.UInt32`` (which keeps the kernel
    cached across steps and chunks).
    """
    return mi.sample_tea_float32(mi.UInt32(index), mi.UInt32(seed), 4)


def stratified(n_rays: int, per_ray: int, near, far, jitter=None) -> Samples:
    """Stratified samples of ``n_rays`` rays between ``near`` and ``far``.

    Args:
        near, far: floats or ``mi.Float`` (n_rays,) per-ray bounds (far > near).
        jitter: ``mi.Float`` (n_rays * per_ray,) in [0, 1), or None for bin centres.
    """
    idx = dr.arange(mi.UInt32, n_rays * per_ray)
    ray = idx // per_ray
    s = mi.Float(idx - ray * per_ray)
    if isinstance(near, mi.Float) and dr.width(near) > 1:
        near, far = dr.gather(mi.Float, near, ray), dr.gather(mi.Float, far, ray)
    delta = (far - near) * (1.0 / per_ray)
    u = 0.5 if jitter is None else jitter
    t = near + (s + u) * delta
    return Samples(t=t, delta=mi.Float(delta) + dr.zeros(mi.Float, n_rays * per_ray), ray=ray,
                   per_ray=per_ray)
