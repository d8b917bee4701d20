"""Volume rendering of a field along rays: rays -> samples -> field -> compositing.

``render_rays`` is the one code path shared by the ``nerf`` integrator (through
``mi.render``) and by training (on batches of rays drawn from the dataset).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from . import compositing, sampler


def render_rays(field, origin, direction, near: float, far: float, samples: int,
                background, jitter_seed=None, jitter_offset=0) -> compositing.Composited:
    """Render R rays through ``field``.

    Args:
        origin ``mi.Point3f`` (R,), direction ``mi.Vector3f`` (R,) unit length.
        near, far: distances along the ray bounding the samples (scene units).
        samples: S, samples per ray; background ``mi.Color3f`` (width 1 or R).
        jitter_seed: None for bin centres, else an int or opaque ``mi.UInt32`` seed for
            the stratified jitter; jitter_offset: index of the first sample in the
            jitter stream (so that chunks of one image draw different numbers).
    Returns:
        ``compositing.Composited`` with per-ray rgb, depth, opacity (and per-sample weights).
    """
    n_rays = dr.width(origin)
    jitter = None if jitter_seed is None else sampler.uniform_jitter(n_rays * samples, jitter_seed, jitter_offset)
    s = sampler.stratified(n_rays, samples, near, far, jitter)
    o = dr.gather(mi.Point3f, origin, s.ray)
    d = dr.gather(mi.Vector3f, direction, s.ray)
    sigma, rgb = field(o + d * s.t, d)
    return compositing.composite(sigma, rgb, s.t, s.delta, samples, background)
