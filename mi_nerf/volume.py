"""Volume rendering of a field along rays: rays -> samples -> field -> compositing.

``render_rays`` is the one code path shared by the ``nerf`` integrator (through
``mi.render``) and by training (on batches of rays drawn from the dataset).

Without an occupancy grid every sample of every ray is evaluated (the report's method).
With one, the samples are the same, but the field is evaluated only at those in occupied
cells of the grid's box, in ``segments`` passes along the rays, each dropping the rays
whose transmittance fell below ``stop_transmittance`` (early termination). Skipped
samples count as zero density, so the compositing is the same sum over the same layout:
the two agree exactly up to the culled densities and the terminated tails.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from . import compositing, sampler

STOP_TRANSMITTANCE = 1e-4


def bucket(n: int) -> int:
    """The padded size for n field evaluations: 2^k * (1, 1.25, 1.5, 1.75), at least 1024.

    At most 25% (on average ~10%) of the evaluations are padding, and a training run
    meets only a few dozen distinct sizes, each compiled once (and cached on disk).
    """
    if n <= 1024:
        return 1024
    step = 1 << (n.bit_length() - 3)
    return -(-n // step) * step


def render_rays(field, origin, direction, near: float, far: float, samples: int,
                background, jitter_seed=None, jitter_offset=0, grid=None, segments: int = 4,
                stop_transmittance: float = STOP_TRANSMITTANCE) -> compositing.Composited:
    """Render R rays through ``field``.

    Args:
        origin ``mi.Point3f`` (R,), direction ``mi.Vector3f`` (R,) unit length.
        near, far: distances along the ray bounding the samples (scene units).
        samples: S, samples per ray; background ``mi.Color3f`` (width 1 or R).
        jitter_seed: None for bin centres, else an int or opaque ``mi.UInt32`` seed for
            the stratified jitter; jitter_offset: index of the first sample in the
            jitter stream (so that chunks of one image draw different numbers).
        grid: an ``OccupancyGrid`` to skip empty space with, or None.
    Returns:
        ``compositing.Composited`` with per-ray rgb, depth, opacity, per-sample weights
        and ``evaluated``, the number of field evaluations.
    """
    n_rays = dr.width(origin)
    jitter = None if jitter_seed is None else sampler.uniform_jitter(n_rays * samples, jitter_seed, jitter_offset)
    s = sampler.stratified(n_rays, samples, near, far, jitter)
    d = dr.gather(mi.Vector3f, direction, s.ray)
    x = mi.Point3f(dr.gather(mi.Point3f, origin, s.ray) + d * s.t)
    if grid is None:
        sigma, rgb = field(x, d)
        out = compositing.composite(sigma, rgb, s.t, s.delta, samples, background)
        out.evaluated = n_rays * samples
        return out

    # The same samples as without the grid; the grid only decides which to evaluate.
    candidate = grid.lookup(x)
    position = dr.arange(mi.UInt32, n_rays * samples) % samples
    sigma = dr.zeros(mi.Float, n_rays * samples)
    rgb = dr.zeros(mi.Color3f, n_rays * samples)
    alive = dr.full(mi.Bool, True, n_rays)
    evaluated = 0
    bounds = [samples * k // segments for k in range(segments + 1)]
    for k in range(segments):
        mask = candidate & (position >= bounds[k]) & (position < bounds[k + 1])
        if k > 0:
            mask &= dr.gather(mi.Bool, alive, s.ray)
        idx = dr.compress(mask)
        count = dr.width(idx)
        if count:
            # Pad to one of a few sizes: Dr.Jit compiles the field's kernels anew for
            # every new array size it meets, and the number of kept samples changes
            # with every batch.
            slot = dr.arange(mi.UInt32, bucket(count))
            valid = slot < dr.opaque(mi.UInt32, count)  # opaque: a literal would recompile
            src = dr.gather(mi.UInt32, idx, slot, valid)
            sig_k, rgb_k = field(dr.gather(mi.Point3f, x, src), dr.gather(mi.Vector3f, d, src))
            # Kept samples are distinct: no two threads add to one element.
            dr.scatter_add(sigma, sig_k, src, valid, mode=dr.ReduceMode.NoConflicts)
            dr.scatter_add(rgb, rgb_k, src, valid, mode=dr.ReduceMode.NoConflicts)
            evaluated += count
        if k + 1 < segments:
            with dr.suspend_grad():  # which rays go on is a decision, not a differentiable value
                tau = dr.select(position < bounds[k + 1], dr.detach(sigma) * s.delta, 0.0)
                alive = dr.exp(-dr.block_sum(tau, samples)) > stop_transmittance
                dr.eval(alive, sigma, rgb)
    out = compositing.composite(sigma, rgb, s.t, s.delta, samples, background)
    out.evaluated = evaluated
    return out
