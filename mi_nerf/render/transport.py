"""The field in Mitsuba's light transport: paths through the scene that pass through the field.

``render_paths`` follows Mitsuba's ``prb.py`` (BSDF sampling, next-event estimation with
multiple importance sampling by the power heuristic, Russian roulette) wavefront style: each
bounce is one pass over the paths still alive, because marching the field launches kernels
of its own. Every segment, from the camera or from a bounce, is marched through the field up
to the next surface (the surface's distance is the field's end). Every shadow ray toward an
emitter is attenuated by the field's transmittance along it (``FieldRenderer.transmittance``:
densities only, through the occupancy grid). A segment that misses the field's box costs no
field evaluation. The field appears in one of two ways:

- ``emissive``: the field emits what was photographed, view-dependent, and absorbs
  (``FieldRenderer.trace``): the segment adds its radiance, composited over black and
  converted to linear, times the path's throughput, and its transmittance T multiplies the
  throughput. It casts shadows and is seen in mirrors and through glass, but the scene's light
  does not change it. The composite along a ray is linear, L = L_field + T L_behind, where the
  camera transport composites in sRGB as the field was trained (srgb_to_linear(C + T
  linear_to_srgb(L_behind))): the two agree where the field is opaque or empty, and differ at
  its soft edges.
- ``lit``: the field is a scattering medium that emits nothing (``FieldRenderer.scatter``):
  a segment scatters at marched sample i with probability T_i alpha_i (free-flight sampling of
  the quadrature's density, so the throughput is unchanged by the choice), where the albedo
  (the field's colour there, linear) multiplies the throughput; the scattering point is a path
  vertex with next-event estimation and phase sampling, MIS-weighted as at surfaces. The phase
  function is ``diffuse`` (cos/pi about the density's normal -grad sigma, the vertex lifted
  one march step along it out of the field: the field as a diffuse surface of its colour, as its
  exported mesh, without a dense field's self-shadowing within one step) or ``isotropic`` (1/(4 pi), Mitsuba's media). An approximation either way: the
  colour was photographed under the capture's light and is read as a reflectance.

Gradients: the paths are recomputed with AD on (``render_paths`` inside ``dr.resume_grad``),
so they reach the field's parameters through every path segment, the image's graph held at
once (no chunked recomputation as in the camera transport); shadow rays' transmittance is a
constant for gradients, and so are the lit field's scattering choices: its gradients reach
the albedo, not the density.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import drjit as dr
import mitsuba as mi

from . import lobes

# Paths shorter than this are never ended by Russian roulette (Mitsuba's ``rr_depth``).
RR_DEPTH = 5
# The isotropic phase function's value and pdf, 1 / (4 pi) per steradian (the ``lit`` field).
ISOTROPIC = 1.0 / (4.0 * math.pi)
# The lit field's phase functions: a surface's lobes (``lobes``), or isotropic.
PHASES = ("diffuse", "isotropic")


def mis_weight(pdf_a, pdf_b):
    """The power heuristic's weight of a sample drawn with density ``pdf_a`` against a strategy
    of density ``pdf_b``: pdf_a^2 / (pdf_a^2 + pdf_b^2), 0 where pdf_a is 0 or where the ratio
    is not finite (an infinite density: a point on an emitter sampling that emitter's plane,
    whose sample carries no light), a constant for gradients (as Mitsuba's ``prb.py``; the
    finite check as Mitsuba's C++ ``mis_weight``). Deltas are handled by the callers."""
    a2 = dr.square(pdf_a)
    w = a2 / dr.fma(pdf_b, pdf_b, a2)
    return dr.detach(dr.select((pdf_a > 0) & dr.isfinite(w), w, 0.0), True)


def render_paths(renderer, scene, sampler, ray, seed: int, max_depth: int, strategies: str = "mis",
                 appearance: str = "emissive", phase: str = "diffuse"):
    """(linear radiance (R,), the camera segment's depth and opacity) of one path per ray
    (``mi.Ray3f`` of width R, from the camera) through ``scene`` and the field of
    ``renderer`` (a ``tracing.FieldRenderer`` with a placement: every segment samples the
    field's box where it crosses it). ``max_depth``: the longest path in vertices, as
    Mitsuba's integrators count (1: the emitters and the field seen directly; a scattering
    event in the field is a vertex). ``strategies``: "mis" (both, weighted), "light"
    (next-event estimation alone) or "bsdf" (BSDF and phase sampling alone): estimates of the
    same radiance, for checking that it is unbiased. ``appearance``: "emissive" or "lit";
    ``phase``: the lit field's phase function, "diffuse" or "isotropic" (``PHASES``)."""
    n = dr.width(ray.o)
    ctx = mi.BSDFContext()
    radiance, beta = dr.zeros(mi.Color3f, n), mi.Color3f(1.0) + dr.zeros(mi.Color3f, n)
    active = dr.full(mi.Bool, True, n)
    prev = (dr.zeros(mi.Interaction3f, n), dr.full(mi.Float, 1.0, n), dr.full(mi.Bool, True, n))
    aovs = None
    for depth in range(max_depth):
        si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=depth == 0, active=active)
        t_end = dr.select(active, dr.select(si.is_valid(), si.t, dr.inf), -1.0)
        seg = _segment(renderer, scene, sampler, ray, t_end, active, seed + 7919 * depth, appearance, phase)
        radiance += dr.select(active, beta * seg.emitted, 0.0)
        beta *= seg.transmittance
        aovs = (seg.depth, seg.opacity) if depth == 0 else aovs
        medium = seg.medium
        surface = active & ~medium
        radiance += _emitter_hit(scene, si, prev, beta, surface, depth == 0, strategies)
        active &= si.is_valid() | medium
        if depth + 1 == max_depth:
            break
        surface &= si.is_valid()
        vertex = mi.Interaction3f(si)
        vertex.p = dr.select(medium, seg.point, si.p)
        vertex.n = dr.select(medium, mi.Normal3f(0.0), si.n)
        if seg.normal is None:  # isotropic: the albedo alone weighs the phase function
            beta = dr.select(medium, beta * seg.albedo, beta)
        bsdf = si.bsdf(ray)
        in_field = InField(medium, seg.normal, seg.albedo, seg.coat, -ray.d)
        radiance += _next_event(renderer, scene, sampler, vertex, si, bsdf, ctx, beta, surface, in_field, strategies)
        ray, weight, prev = _scattered(sampler, vertex, si, bsdf, ctx, surface, in_field)
        beta *= weight
        if depth + 1 >= RR_DEPTH:
            q = dr.minimum(dr.max(beta), 0.95)
            survive = sampler.next_1d(active) < q
            beta = dr.select(survive, beta / q, 0.0)
        active &= dr.max(beta) > 0
        sampler.schedule_state()
        dr.eval(radiance, beta, active, ray, prev)
    return (radiance, *aovs)


class Segment(NamedTuple):
    """A path segment through the field (``_segment``): the field's radiance it adds (times the
    throughput) and the transmittance that multiplies the throughput (``emissive``), or whether
    the path scatters in the field, the scattering vertex's point, albedo and, for the diffuse
    phase function, normal (None: isotropic) (``lit``); the segment's depth and opacity
    (the camera segment's are the AOVs); the vertex's clear coat weight (``lobes``)."""
    emitted: object
    transmittance: object
    medium: object
    point: object
    albedo: object
    normal: object
    depth: object
    opacity: object
    coat: object


def _segment(renderer, scene, sampler, ray, t_end, active, seed: int, appearance: str, phase: str) -> Segment:
    """The path segments ``ray`` up to the next surface (``t_end``) through the field.
    ``emissive``: the field's radiance and transmittance along them (``FieldRenderer.trace``);
    ``lit``: a free flight (``FieldRenderer.scatter``): the path scatters with probability 1 - T,
    otherwise passes unchanged; a diffuse phase's vertex is lifted one march step along its
    normal, out of the field's surface, as a surface's rays are offset. The lit segment's depth
    and opacity are those of the sampled event (their mean over a pixel's samples is the
    emissive segment's)."""
    n = dr.width(ray.o)
    if appearance == "lit":
        medium, t_s, albedo, coat, *facing = renderer.scatter(ray.o, ray.d, t_end, sampler.next_1d(active), seed,
                                                              normals=phase == "diffuse")
        medium &= active
        normal = facing[0] if facing else None
        point = ray(t_s) if normal is None else ray(t_s) + normal * facing[1]
        return Segment(0.0, 1.0, medium, point, albedo, normal, dr.select(medium, t_s, 0.0),
                       dr.select(medium, 1.0, 0.0), coat)
    emitted, depth, opacity = renderer.trace(scene, ray, seed, behind=(t_end, dr.zeros(mi.Color3f, n)))
    return Segment(emitted, 1.0 - opacity, dr.full(mi.Bool, False, n), mi.Point3f(0.0), mi.Color3f(0.0), None, depth,
                   opacity, 0.0)


def _emitter_hit(scene, si, prev, beta, active, first: bool, strategies: str):
    """The radiance of an emitter the path's segment reached (a shape's, or the environment's
    where the ray leaves the scene), weighted against next-event estimation's chance of having
    found it from the previous vertex ``prev`` (its interaction, the pdf of the direction
    sampled there, whether that was a delta)."""
    prev_it, prev_pdf, prev_delta = prev
    ds = mi.DirectionSample3f(scene, si=si, ref=prev_it)
    if first or strategies == "bsdf":
        mis = 1.0
    elif strategies == "light":  # (found by next-event estimation, unless through a delta)
        mis = dr.select(prev_delta, 1.0, 0.0)
    else:
        em_pdf = scene.pdf_emitter_direction(prev_it, ds, ~prev_delta)
        mis = dr.select(prev_delta, 1.0, mis_weight(prev_pdf, em_pdf))
    return dr.select(active, beta * mis * ds.emitter.eval(si, active), 0.0)


class InField(NamedTuple):
    """The lanes that scatter in the field and their vertex: its normal (None: isotropic),
    albedo and coat weight, and wi, the unit direction back along the incoming ray."""
    medium: object
    normal: object
    albedo: object
    coat: object
    wi: object


def _field_lobe(in_field, wo):
    """(f cos, density) of the field's vertex toward ``wo``: ``lobes.evaluate`` for the
    diffuse phase, the isotropic phase function otherwise."""
    if in_field.normal is None:
        return ISOTROPIC, ISOTROPIC
    return lobes.evaluate(in_field.normal, in_field.wi, wo, in_field.albedo, in_field.coat)


def _next_event(renderer, scene, sampler, vertex, si, bsdf, ctx, beta, surface, in_field, strategies: str):
    """The radiance of an emitter sampled from ``vertex`` (visibility by the scene's shapes and
    the field's transmittance along the shadow ray), times the BSDF of the ``surface`` lanes'
    interaction ``si`` or the phase function of the lanes that scattered in the field
    (``in_field``: their mask, the phase function's normal or None), MIS-weighted against BSDF
    or phase sampling."""
    medium = in_field.medium
    active = (surface & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)) | medium
    if strategies == "bsdf":
        return dr.zeros(mi.Color3f, dr.width(si.p))
    ds, em_weight = scene.sample_emitter_direction(vertex, sampler.next_2d(active), True, active)
    active &= ds.pdf != 0.0
    value, pdf = bsdf.eval_pdf(ctx, si, si.to_local(ds.d), active & ~medium)
    lobe_value, lobe_pdf = _field_lobe(in_field, ds.d)
    value, pdf = dr.select(medium, lobe_value, value), dr.select(medium, lobe_pdf, pdf)
    mis = dr.select(ds.delta, 1.0, mis_weight(ds.pdf, pdf)) if strategies == "mis" else 1.0
    shadow = renderer.transmittance(vertex.p, ds.d, dr.select(active, ds.dist, -1.0))
    return dr.select(active, beta * mis * value * em_weight * shadow, 0.0)


def _scattered(sampler, vertex, si, bsdf, ctx, surface, in_field):
    """The next ray of each path (BSDF sampling at surfaces, phase sampling in the field:
    weight 1), its throughput weight, and the vertex's (interaction, pdf of the direction,
    delta) for the next emitter hit's MIS weight."""
    medium = in_field.medium
    sample, weight = bsdf.sample(ctx, si, sampler.next_1d(surface), sampler.next_2d(surface), surface)
    u1, u2 = sampler.next_1d(medium), sampler.next_2d(medium)
    if in_field.normal is None:  # isotropic: its own sampling density, weight 1
        wo, wo_pdf, lobe_weight, mirror = mi.warp.square_to_uniform_sphere(u2), mi.Float(ISOTROPIC), 1.0, False
    else:  # (the coat's mirror is a delta, as a smooth BSDF's)
        wo, lobe_weight, wo_pdf, mirror = lobes.sample(in_field.normal, in_field.wi, in_field.albedo, in_field.coat,
                                                       u1, u2)
    d = dr.select(medium, wo, si.to_world(sample.wo))
    ray = si.spawn_ray(d)
    ray.o = dr.select(medium, vertex.p, ray.o)
    delta = dr.select(medium, mirror, mi.has_flag(sample.sampled_type, mi.BSDFFlags.Delta))
    return ray, dr.select(medium, lobe_weight, weight), (vertex, dr.select(medium, wo_pdf, sample.pdf), delta)
