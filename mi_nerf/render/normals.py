"""The shading normal of a field's surface, from the depth of rays beside the one that meets it.

A trained field's density is exact where the cameras constrain it (where its surfaces show)
and arbitrary inside its objects, and its gradient -grad sigma, at the scale of the finest
hash-grid cells, is mostly that noise: on the project's lego ~30 degrees from the true
normals (median). Its *depth* is what the photographs fix. So, as depth-map normals are made,
a ray o + t d that meets the field at distance t gets the normal of the plane through the
surface points of four probe rays parallel to it, offset by +-``eps`` along two
directions perpendicular to d:

    q_k = p_k + d t_k,   p_k = o + (t - L) d + eps e_k,   n ~ (q_1 - q_2) x (q_3 - q_4),

each probe marched over [0, 2 L] to the sample where its transmittance falls to 1/2
(``FieldRenderer.flight``: densities alone, through the occupancy grid) and its point moved to
where the density crosses a march step's opacity of 1/2 near there (``_refined``: marched
samples sit at steps' centres, which would make a plane seen obliquely a staircase), the
normal turned to face -d. Where one probe of a pair misses the surface (its transmittance stays
above 1/2: the ray meets an edge), that axis takes the chord from the other to the ray's own
crossing (a fifth probe along the ray, found and refined as theirs); where both miss, the
normal falls back to -grad sigma (``FieldRenderer.gradient_normals``). The
same function serves training (``train.materials``, at the expected surface points of camera
rays) and rendering (``transport``'s lit field, at its scattering points), so a field is lit
with the normals its albedo was fitted under.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

# How far a surface point is lifted along its normal before rays leave it (shadow rays, the
# light it gathers), in march steps: out of the surface's own soft shell of density.
LIFT_STEPS = 2.0
# The probes' offset and half-length, in march steps of the field (``FieldRenderer.step``).
EPS_STEPS = 2.0
LENGTH_STEPS = 8.0
# The search for where a probe's density crosses a step's opacity of 1/2 (``_refined``).
BRACKET_STEPS = 1.5
BISECTIONS = 10


def probe(renderer, o, d, t):
    """Unit world normals (``mi.Vector3f`` (R,)) of the field's surface where world rays
    ``o`` + t ``d`` (unit d) meet it at distance ``t`` (``mi.Float``, scene units), facing -d."""
    n = dr.width(o)
    frame = mi.Frame3f(d)
    scale = 1.0 if renderer.placement is None else renderer.placement.rays(o, d)[2]
    eps = EPS_STEPS * renderer.step / scale + dr.zeros(mi.Float, n)
    length = LENGTH_STEPS * renderer.step / scale + dr.zeros(mi.Float, n)
    base = o + d * (t - length)
    offsets = (frame.s, -frame.s, frame.t, -frame.t, mi.Vector3f(0.0))   # (the last: the ray itself)
    starts = [base + eps * e for e in offsets]
    origin = mi.Point3f(*[dr.concat([s[i] for s in starts]) for i in range(3)])
    direction = mi.Vector3f(*[dr.concat([d[i]] * 5) for i in range(3)])
    reach = dr.concat([2.0 * length] * 5)
    # Where each probe's optical depth reaches ln 2 (its transmittance 1/2), refined to where the
    # density crosses a step's opacity of 1/2 within a step and a half of it.
    hit, t_hit, _, _ = renderer.flight(origin, direction, reach, math.log(2.0))
    t_probe = _refined(renderer, origin, direction, t_hit, dr.concat([scale + dr.zeros(mi.Float, n)] * 5))
    q = mi.Point3f(origin + direction * t_probe)
    k = dr.arange(mi.UInt32, n)
    point = [dr.gather(mi.Point3f, q, k + j * n) for j in range(5)]
    seen = [dr.gather(mi.Bool, hit, k + j * n) for j in range(5)]
    centre = dr.select(seen[4], point[4], mi.Point3f(o + d * t))
    # Along each axis the chord of its two probes, or, where one missed (an edge), of the one
    # that hit and the ray's own crossing (found and refined as the probes').
    u = dr.select(seen[0] & seen[1], point[0] - point[1], dr.select(seen[0], point[0] - centre, centre - point[1]))
    v = dr.select(seen[2] & seen[3], point[2] - point[3], dr.select(seen[2], point[2] - centre, centre - point[3]))
    normal = dr.normalize(dr.cross(u, v))
    normal = dr.select(dr.dot(normal, d) > 0, -normal, normal)
    fallback = ~((seen[0] | seen[1]) & (seen[2] | seen[3])) | ~dr.all(dr.isfinite(normal))
    if dr.any(fallback):
        normal = dr.select(fallback, renderer.gradient_normals(o + d * t, d), normal)
    normal = mi.Vector3f(normal)
    dr.eval(normal)
    return normal


def _refined(renderer, o, d, t, scale):
    """The distance along world rays ``o`` + t ``d`` near ``t`` (scene units) where the field's
    density crosses ln 2 / dt (a march step's opacity of 1/2), by ``BISECTIONS`` bisections over
    t +- ``BRACKET_STEPS`` steps; ``t`` where it does not cross there. The composited depth of
    a surface sharper than one step is the centre of the step it lies in: the crossing puts it
    where it is within the step (``scale``: field units per scene unit)."""
    dt = renderer.step / scale
    level = math.log(2.0) / renderer.step
    density = lambda u: renderer.field.density(renderer.field_points(o + d * u)) - level  # noqa: E731
    lo, hi = t - BRACKET_STEPS * dt, t + BRACKET_STEPS * dt
    brackets = (density(lo) < 0) & (density(hi) >= 0)
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        inside = density(mid) >= 0
        lo, hi = dr.select(inside, lo, mid), dr.select(inside, mid, hi)
        dr.eval(lo, hi)
    return dr.select(brackets, 0.5 * (lo + hi), t)
