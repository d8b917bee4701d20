"""Optical depth along rays through the field, marched and evaluated a few samples at a time:
the shadow rays' transmittance and the ``lit`` field's free-flight sampling
(``tracing.FieldRenderer.transmittance`` and ``scatter``).

Each wave marches the rays still going on to their next kept samples (``march.advance``: the
samples ``march.march`` keeps, in the same order), evaluates the field's density there and
adds tau_i = sigma_i delta_i to each ray's optical depth, sample by sample, until it reaches
the ray's ``target``. With target = -log(1 - u), u uniform, the sample where it does is where a
free flight ends: ray r stops at sample i with probability T_i alpha_i (T_i = exp(-sum_{j<i}
tau_j), alpha_i = 1 - exp(-tau_i)) and passes with probability T. With target = -log(stop), a
shadow ray ends once its transmittance is below ``stop`` (what lies behind changes it by less
than that). No sample behind that point is placed or evaluated, as in the streamed renderer
(``volume._deferred_streamed``): a path vertex on the field's surface looks at a few samples,
not at the box's whole chord. Nothing here is differentiated.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from . import compositing, march

# Samples per ray of the waves, the last repeated: shadow rays and flights mostly end within
# their first samples (they start on the field's surface or miss its content).
WIDTHS = (4, 4, 8, 16, 32)


def optical_depth(field, grid, origin, direction, near: float, far: float, steps: int, target,
                  jitter_seed=None, t_max=None):
    """Per ray of ``origin`` / unit ``direction`` (R,), marched as ``march.march`` marches:
    (``mi.Float`` tau: the optical depth up to the sample where it reaches ``target``, or of the
    whole march; ``mi.Bool``: it reached it; ``mi.Float``: that sample's distance t, 0 where
    none). ``target``: a float, or ``mi.Float`` (R,)."""
    n = dr.width(origin)
    tau_out, t_out, hit_out = dr.zeros(mi.Float, n), dr.zeros(mi.Float, n), dr.zeros(mi.Bool, n)
    target = mi.Float(target) + dr.zeros(mi.Float, n)
    first, last = march.bins(grid, origin, direction, near, far, steps, t_max)
    alive = dr.compress(first < last)
    k, last = dr.gather(mi.UInt32, first, alive), dr.gather(mi.UInt32, last, alive)
    tau = dr.zeros(mi.Float, dr.width(alive))
    wave = 0
    with dr.suspend_grad():
        while dr.width(alive):
            o, d = dr.gather(mi.Point3f, origin, alive), dr.gather(mi.Vector3f, direction, alive)
            t_end = None if t_max is None else dr.gather(mi.Float, t_max, alive)
            s, k = march.advance(grid, o, d, alive, k, last, near, far, steps, WIDTHS[min(wave, len(WIDTHS) - 1)],
                                 jitter_seed, 0, t_end)
            sigma = dr.zeros(mi.Float, dr.width(s.t))
            src, valid, count = march.padded_indices(s.valid)
            if count:
                ray = dr.gather(mi.UInt32, s.ray, src)
                x = dr.gather(mi.Point3f, o, ray) + dr.gather(mi.Vector3f, d, ray) * dr.gather(mi.Float, s.t, src)
                dr.scatter(sigma, field.density(x), src, valid, mode=dr.ReduceMode.NoConflicts)
            tau, reached, t_hit = compositing.depth_to_target(sigma, s, tau, dr.gather(mi.Float, target, alive))
            dr.scatter(tau_out, tau, alive)
            dr.scatter(hit_out, reached, alive)
            dr.scatter(t_out, t_hit, alive)
            keep = dr.compress((k < last) & ~reached)
            alive, k, last, tau = (dr.gather(type(a), a, keep) for a in (alive, k, last, tau))
            dr.eval(alive, k, last, tau, tau_out, hit_out, t_out)
            wave += 1
    return tau_out, hit_out, t_out

