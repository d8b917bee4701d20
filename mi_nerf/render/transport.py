"""The field in Mitsuba's light transport: paths through the scene that pass through the field.

``render_paths`` follows Mitsuba's ``prb.py`` (BSDF sampling, next-event estimation with
multiple importance sampling by the power heuristic, Russian roulette) wavefront style: each
bounce is one pass over the paths still alive, because marching the field launches kernels
of its own. Every segment, from the camera or from a bounce, is marched through the field up
to the next surface (``FieldRenderer.trace`` with the surface's distance as the field's end):
the field's radiance, composited over black and converted to linear, times the path's
throughput is added, and the field's transmittance T multiplies the throughput. Every shadow
ray toward an emitter is attenuated by the field's transmittance along it
(``FieldRenderer.transmittance``: densities only, through the occupancy grid). A path
segment that misses the field's box costs no field evaluation.

The ``emissive`` appearance (the one built): the field emits what was photographed,
view-dependent, and absorbs. It casts shadows and is seen in mirrors and through glass, but
the scene's light does not change it. The composite along a ray is linear,
L = L_field + T L_behind, where the camera transport composites in sRGB as the field was
trained (srgb_to_linear(C + T linear_to_srgb(L_behind))): the two agree where the field is
opaque or empty, and differ at its soft edges.

Gradients: the paths are recomputed with AD on (``render_paths`` inside ``dr.resume_grad``),
so they reach the field's parameters through every path segment, the image's graph held at
once (no chunked recomputation as in the camera transport); shadow rays' transmittance is a
constant for gradients.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

# Paths shorter than this are never ended by Russian roulette (Mitsuba's ``rr_depth``).
RR_DEPTH = 5


def mis_weight(pdf_a, pdf_b):
    """The power heuristic's weight of a sample drawn with density ``pdf_a`` against a strategy
    of density ``pdf_b``: pdf_a^2 / (pdf_a^2 + pdf_b^2), 0 where pdf_a is 0 (deltas are
    handled by the callers), a constant for gradients (as Mitsuba's ``prb.py``)."""
    a2 = dr.square(pdf_a)
    return dr.detach(dr.select(pdf_a > 0, a2 / dr.fma(pdf_b, pdf_b, a2), 0.0), True)


def render_paths(renderer, scene, sampler, ray, seed: int, max_depth: int, strategies: str = "mis"):
    """(linear radiance (R,), the camera segment's depth and opacity) of one path per ray
    (``mi.Ray3f`` of width R, from the camera) through ``scene`` and the field of
    ``renderer`` (a ``tracing.FieldRenderer`` with a placement: every segment samples the
    field's box where it crosses it). ``max_depth``: the longest path in vertices, as
    Mitsuba's integrators count (1: the emitters and the field seen directly). ``strategies``:
    "mis" (both, weighted), "light" (next-event estimation alone) or "bsdf" (BSDF sampling
    alone): estimates of the same radiance, for checking that it is unbiased."""
    n = dr.width(ray.o)
    ctx = mi.BSDFContext()
    radiance, beta = dr.zeros(mi.Color3f, n), mi.Color3f(1.0) + dr.zeros(mi.Color3f, n)
    active = dr.full(mi.Bool, True, n)
    prev_si, prev_pdf, prev_delta = dr.zeros(mi.Interaction3f, n), dr.full(mi.Float, 1.0, n), dr.full(mi.Bool, True, n)
    depth_aov = opacity_aov = None
    for depth in range(max_depth):
        si = scene.ray_intersect(ray, ray_flags=mi.RayFlags.All, coherent=depth == 0, active=active)
        t_end = dr.select(active, dr.select(si.is_valid(), si.t, dr.inf), -1.0)
        emitted, field_depth, opacity = renderer.trace(scene, ray, seed + 7919 * depth,
                                                       behind=(t_end, dr.zeros(mi.Color3f, n)))
        if depth == 0:
            depth_aov, opacity_aov = field_depth, opacity
        radiance += dr.select(active, beta * emitted, 0.0)
        beta *= 1.0 - opacity
        # An emitter hit (a shape's, or the environment's where the ray leaves the scene),
        # weighted against next-event estimation's chance of having found it.
        ds = mi.DirectionSample3f(scene, si=si, ref=prev_si)
        if depth == 0 or strategies == "bsdf":
            mis = 1.0
        elif strategies == "light":  # (found by next-event estimation, unless through a delta)
            mis = dr.select(prev_delta, 1.0, 0.0)
        else:
            em_pdf = scene.pdf_emitter_direction(prev_si, ds, ~prev_delta)
            mis = dr.select(prev_delta, 1.0, mis_weight(prev_pdf, em_pdf))
        radiance += dr.select(active, beta * mis * ds.emitter.eval(si, active), 0.0)
        active &= si.is_valid()
        if depth + 1 == max_depth:
            break
        bsdf = si.bsdf(ray)
        radiance += _next_event(renderer, scene, sampler, si, bsdf, ctx, beta, active, strategies)
        sample, weight = bsdf.sample(ctx, si, sampler.next_1d(active), sampler.next_2d(active), active)
        beta *= weight
        ray = si.spawn_ray(si.to_world(sample.wo))
        prev_si, prev_pdf = mi.Interaction3f(si), sample.pdf
        prev_delta = mi.has_flag(sample.sampled_type, mi.BSDFFlags.Delta)
        if depth + 1 >= RR_DEPTH:
            q = dr.minimum(dr.max(beta), 0.95)
            survive = sampler.next_1d(active) < q
            beta = dr.select(survive, beta / q, 0.0)
        active &= dr.max(beta) > 0
        sampler.schedule_state()
        dr.eval(radiance, beta, active, ray, prev_si, prev_pdf, prev_delta)
    # A path whose estimate is not finite counts as no light: one in ~10^5 in the showcase scene
    # (the field's segments and shadow rays stay finite there; the cause is not found yet).
    return dr.select(dr.isfinite(dr.sum(radiance)), radiance, 0.0), depth_aov, opacity_aov


def _next_event(renderer, scene, sampler, si, bsdf, ctx, beta, active, strategies: str):
    """The radiance of an emitter sampled from ``si`` (visibility by the scene's shapes and the
    field's transmittance along the shadow ray), MIS-weighted against BSDF sampling."""
    active = active & mi.has_flag(bsdf.flags(), mi.BSDFFlags.Smooth)
    if strategies == "bsdf":
        return dr.zeros(mi.Color3f, dr.width(si.p))
    ds, em_weight = scene.sample_emitter_direction(si, sampler.next_2d(active), True, active)
    active &= ds.pdf != 0.0
    value, pdf = bsdf.eval_pdf(ctx, si, si.to_local(ds.d), active)
    mis = dr.select(ds.delta, 1.0, mis_weight(ds.pdf, pdf)) if strategies == "mis" else 1.0
    shadow = renderer.transmittance(si.p, ds.d, dr.select(active, ds.dist, -1.0))
    return dr.select(active, beta * mis * value * em_weight * shadow, 0.0)
