"""The light a field's surface receives: where camera rays meet the field, and the irradiance
there from a scene's emitters, through the field and its radiance.

``surfaces`` finds, for camera rays, the field's expected surface point (the ray's expected
depth sum_i w_i t_i / O), its opacity O and its shading normal (``normals.probe``).

``reflected`` estimates at surface points x with unit normals n the radiance a white
Lambertian surface there reflects, S = E / pi with

    E(x, n) = integral over the hemisphere of n of L_i(x, w) max(0, n . w) dw,
    L_i(x, w) = L_field(x, w) + T(x, w) L_light(x, w),

where T is the field's transmittance from x along w (its own shadow), L_field the radiance of
the emissive field seen from x along w (composited over black: the light the rest of the
object reflects onto x, read from the trained field as TensoIR reads its radiance field as an
indirect-light cache) and L_light what the light scene (emitters, and the shapes that carry
them) shows along w. So the shading is exact for direct light, with visibility through the
field, and its indirect light is one bounce deep, taken from the photographs. A surface of
albedo a then shows a S.

The estimator takes, per point, K directions by next-event estimation (the light scene's
emitter sampling: an environment map importance-sampled, point and directional lights
exactly) and K by cosine-weighted sampling of the hemisphere, combined by the power
heuristic (``transport.mis_weight``); the field's radiance, which next-event estimation
cannot sample, comes from the cosine directions alone (weight 1). Each is unbiased, and so
is S (``tests/test_irradiance.py``: a ball under a constant sky, a ball in another's shadow).
With ``through_coat``, the same samples also give S_T, the light a clear coat lets through to
the paint (each direction's L_i cos / pi times t(n . w), 1 - F over its mean: ``lobes.through``), for a coated
surface's diffuse lobe. Rays leave from x lifted ``offset`` along n, out of the surface's own density.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from . import normals
from .normals import LIFT_STEPS
from .lobes import mirror, through
from .transport import mis_weight

# Points per pass of ``reflected`` (each with 2 K rays).
CHUNK = 1 << 14


def surfaces(renderer, o, d):
    """(world points ``mi.Point3f``, unit normals ``mi.Vector3f``, opacity ``mi.Float``) where
    camera rays (from their centres ``o``, unit ``d``; world) meet the field: the expected
    surface point, and its normal facing the camera; rays of zero opacity get o."""
    n = dr.width(o)
    behind = (dr.full(mi.Float, dr.inf, n), dr.zeros(mi.Color3f, n))
    _, depth, opacity = renderer.trace(None, mi.Ray3f(o, d), behind=behind)
    t = depth / dr.maximum(opacity, 1e-6)
    x = mi.Point3f(o + d * t)
    normal = normals.probe(renderer, o, d, t)
    dr.eval(x, normal, opacity)
    return x, normal, opacity


def reflected(renderer, light, x, normal, samples: int = 16, seed: int = 0, offset: float | None = None,
              cache: bool = True, through_coat: bool = False):
    """S (``mi.Color3f`` (M,), linear) at world points ``x`` with unit normals ``normal``
    under the emitters of the scene ``light`` (see the module's docstring), ``samples`` = K
    directions per strategy; ``offset``: how far the rays leave the surface, scene units
    (None: two of the field's march steps); ``cache``: the emissive field's radiance as the
    indirect light (False: the light scene's alone, direct light with the field's shadows);
    ``through_coat``: (S, S_T) from the same samples."""
    def estimate(it, ns, rng, take):
        (e, cos_e), (h, cos_h) = (_from_emitters(renderer, light, it, ns, rng),
                                  _from_hemisphere(renderer, light, it, ns, rng, seed, cache))
        return (e + h, e * through(cos_e) + h * through(cos_h)) if through_coat else e + h
    return _per_point(renderer, x, normal, samples, seed * 2654435761 + 1442695040888963407, offset, estimate)


def coat(renderer, light, x, normal, view, seed: int = 0, offset: float | None = None):
    """R (``mi.Color3f`` (M,), linear): the radiance a smooth clear coat (a dielectric of index
    ``COAT_IOR`` over the surface, a mirror: ``lobes``) at world points ``x`` with unit normals
    ``normal`` reflects toward the camera along unit ``view`` (from the camera to x):

        R = F(n . -view) L_i(x, reflect(-view, n)),

    L_i as in ``reflected`` (the field's radiance and the light behind it); zero where the view
    meets the surface from behind. A coat reflects what surrounds the surface, so under a sky it
    is bluish on every colour: without it the sky's reflection is read as part of the albedo; a
    point or directional light it reflects in no direction but one (none of a camera's)."""
    def estimate(it, ns, rng, take):
        d, weight, valid = mirror(ns, -take(mi.Vector3f, view))
        field, opacity, emitter, _ = incoming(renderer, light, it, d, seed)
        return dr.select(valid, weight * (field + (1.0 - opacity) * emitter), 0.0)
    return _per_point(renderer, x, normal, 1, seed * 2654435761 + 7, offset, estimate)


def lifted(x, normal, idx, lift) -> tuple:
    """(an interaction at each world point ``x[idx]`` lifted ``lift`` along its unit normal,
    those normals ``mi.Vector3f``): where rays leave a surface point."""
    ns = dr.gather(mi.Vector3f, normal, idx)
    it = dr.zeros(mi.Interaction3f, dr.width(idx))
    it.p = dr.gather(mi.Point3f, x, idx) + ns * lift
    return it, ns


def _per_point(renderer, x, normal, samples: int, stream: int, offset, estimate):
    """The mean of ``samples`` estimates per world point ``x`` (unit ``normal``), in passes of
    ``CHUNK`` points: ``estimate(it, ns, rng, take)`` (a ``mi.Color3f``, or a tuple of them:
    then a tuple of means) for each point's copies, ``it`` the
    interaction at the point lifted ``offset`` along its normal (None: ``LIFT_STEPS`` march
    steps), ``ns`` the normals, ``rng`` a ``mi.PCG32`` (sequence ``stream``), ``take(type, a)``
    the copies' values of a per-point array ``a``."""
    m = dr.width(x)
    out = None
    lift = LIFT_STEPS * renderer.step if offset is None else offset
    for start in range(0, m, CHUNK):
        k = min(CHUNK, m - start)
        copy = dr.arange(mi.UInt32, k * samples) // samples
        idx = copy + start
        it, ns = lifted(x, normal, idx, lift)
        rng = mi.PCG32(k * samples, dr.arange(mi.UInt64, k * samples) + start * samples, mi.UInt64(stream))
        value = estimate(it, ns, rng, lambda kind, a: dr.gather(kind, a, idx))
        values = value if isinstance(value, tuple) else (value,)
        out = out or [dr.zeros(mi.Color3f, m) for _ in values]
        for total, v in zip(out, values):
            sums = dr.zeros(mi.Color3f, k)
            dr.scatter_add(sums, v, copy)
            dr.scatter(total, sums / samples, dr.arange(mi.UInt32, k) + start)
        dr.eval(out)
    return out[0] if len(out) == 1 else tuple(out)


def incoming(renderer, light, it, d, seed: int):
    """Along unit directions ``d`` from ``it``: (the emissive field's radiance, composited over
    black; its opacity; the radiance of the light scene behind it; that emitter's direction
    sample, for MIS weights)."""
    ray = mi.Ray3f(it.p, d)
    si = light.ray_intersect(ray)
    field, _, opacity = renderer.trace(light, ray, seed, behind=(dr.select(si.is_valid(), si.t, dr.inf),
                                                                 dr.zeros(mi.Color3f, dr.width(d))))
    ds = mi.DirectionSample3f(light, si=si, ref=it)
    return field, opacity, ds.emitter.eval(si), ds  # (no emitter there: zero)


def _from_emitters(renderer, light, it, ns, rng):
    """Next-event estimation's part of S (and the cosine of its direction to the normal): an
    emitter direction, the field's transmittance along it, cos / pi, weighted against cosine
    sampling."""
    u = mi.Point2f(rng.next_float32(), rng.next_float32())
    ds, weight = light.sample_emitter_direction(it, u, True)
    cos = dr.dot(ns, ds.d)
    active = (ds.pdf > 0) & (cos > 0) & (dr.max(weight) > 0)
    shadow = renderer.transmittance(it.p, ds.d, dr.select(active, ds.dist, -1.0))
    pdf_cos = dr.maximum(cos, 0.0) * dr.inv_pi
    mis = dr.select(ds.delta, 1.0, mis_weight(ds.pdf, pdf_cos))
    return dr.select(active, weight * shadow * pdf_cos * mis, 0.0), cos


def _from_hemisphere(renderer, light, it, ns, rng, seed: int, cache: bool = True):
    """Cosine sampling's part of S (and the cosine of its direction to the normal): the
    emissive field's radiance along a direction, plus the light behind it through the field's
    transmittance, weighted against next-event estimation (cos / pi over its density is 1)."""
    local = mi.warp.square_to_cosine_hemisphere(mi.Point2f(rng.next_float32(), rng.next_float32()))
    pdf_cos = local.z * dr.inv_pi
    field, opacity, emitter, ds = incoming(renderer, light, it, mi.Frame3f(ns).to_world(local), seed)
    behind = emitter * mis_weight(pdf_cos, light.pdf_emitter_direction(it, ds, True)) * (1.0 - opacity)
    return dr.select(local.z > 0, (field if cache else 0.0) + behind, 0.0), local.z
