"""The shading normal of a field's surface, from the depth of rays beside the one that meets it.

A trained field's density is exact where the cameras constrain it (where its surfaces show)
and arbitrary inside its objects, and its gradient -grad sigma, at the scale of the finest
hash-grid cells, is mostly that noise: on the project's lego ~30 degrees from the true
normals (median). Its *depth* is what the photographs fix. So, as depth-map normals are made,
a ray o + t d that meets the field at distance t gets the normal of the plane fitted to the
surface points of ``RING`` probe rays parallel to it, on a circle of radius ``eps`` about it in
the plane perpendicular to d (at angles 2 pi j / ``RING``), and of the ray itself:

    q_j = p_j + d t_j,   p_j = o + (t - L) d + eps (u_j e_1 + v_j e_2),

each probe marched over [0, 2 L] to the sample where its transmittance falls to 1/2
(``FieldRenderer.flight``: densities alone, through the occupancy grid) and its point moved to
where the density crosses a march step's opacity of 1/2 near there (``_refined``: marched
samples sit at steps' centres, which would make a plane seen obliquely a staircase). In the
probes' own frame (u, v along e_1, e_2 and h = t_j along d, in march steps) a plane h = c + a u
+ b v is fitted by least squares (the ray's own point counting twice), and the normal is (a e_1
+ b e_2 - d) normalized, facing -d.

Which probes the plane is fitted to (``_plane``): first every probe that hit, ``FITS`` times
(iteratively reweighted: a probe's weight 1 / (1 + (r / ``TAU_STEPS``)^2) from its residual r
of the previous fit; a probe that misses, its transmittance staying above 1/2, weighs 0). But
most of a detailed object's surface lies within a ring's radius of an edge or a crease, where
that plane leans toward the other face. So where its rms residual exceeds ``CREASE_STEPS``, the
ring's ``RING`` half-rings (``SECTOR`` consecutive probes, a half-disc on one side of a line
through the ray) are each fitted with the ray's point, and the one that fits best (the least
squared residual) gives the plane: beside a crease, the half on the ray's own face. A half-ring
counts only where all its probes hit (beside a silhouette, where some miss on both sides, the
whole ring's plane stays). Where the whole ring fits, on a smooth face, it stays too: a half-ring
on a curved surface is tilted toward its own side (its centroid is off the ray). The half-rings
are the same whatever the scene's axes (the ring turns with the ray). Where fewer than three
probes hit, the normal falls back to -grad sigma (``FieldRenderer.gradient_normals``). The same function serves training
(``train.materials``, at the expected surface points of camera rays) and rendering
(``transport``'s lit field, at its scattering points), so a field is lit with the normals its
albedo was fitted under.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi

# How far a surface point is lifted along its normal before rays leave it (shadow rays, the
# light it gathers), in march steps: out of the surface's own soft shell of density.
LIFT_STEPS = 2.0
# The probes: how many on the circle, how many of them make a half-ring, the circle's radius and
# the probes' half-length in march steps of the field (``FieldRenderer.step``); the whole ring's
# fit: its passes, its residuals' scale, and the rms residual above which a half-ring is taken.
RING = 8
SECTOR = 5
EPS_STEPS = 1.5
LENGTH_STEPS = 8.0
FITS = 3
TAU_STEPS = 1.0
CREASE_STEPS = 0.1
# The probes' (u, v) offsets from the ray, in march steps: the ring, then the ray itself.
OFFSETS = tuple((EPS_STEPS * math.cos(2 * math.pi * j / RING), EPS_STEPS * math.sin(2 * math.pi * j / RING))
                for j in range(RING)) + ((0.0, 0.0),)
# The search for where a probe's density crosses a step's opacity of 1/2 (``_refined``).
BRACKET_STEPS = 1.5
BISECTIONS = 10


def probe(renderer, o, d, t):
    """Unit world normals (``mi.Vector3f`` (R,)) of the field's surface where world rays
    ``o`` + t ``d`` (unit d) meet it at distance ``t`` (``mi.Float``, scene units), facing -d."""
    n = dr.width(o)
    frame = mi.Frame3f(d)
    scale = 1.0 if renderer.placement is None else renderer.placement.rays(o, d)[2]
    unit = renderer.step / scale + dr.zeros(mi.Float, n)   # a march step, scene units
    length = LENGTH_STEPS * unit
    count = len(OFFSETS)
    base = o + d * (t - length)
    starts = [base + unit * (u * frame.s + v * frame.t) for u, v in OFFSETS]
    origin = mi.Point3f(*[dr.concat([s[i] for s in starts]) for i in range(3)])
    direction = mi.Vector3f(*[dr.concat([d[i]] * count) for i in range(3)])
    # Where each probe's optical depth reaches ln 2 (its transmittance 1/2), refined to where the
    # density crosses a step's opacity of 1/2 within a step and a half of it.
    hit, t_hit, _, _ = renderer.flight(origin, direction, dr.concat([2.0 * length] * count), math.log(2.0))
    t_probe = _refined(renderer, origin, direction, t_hit, dr.concat([scale + dr.zeros(mi.Float, n)] * count))
    k = dr.arange(mi.UInt32, n)
    depth = [dr.gather(mi.Float, t_probe, k + j * n) / unit - LENGTH_STEPS for j in range(count)]
    seen = [dr.gather(mi.Bool, hit, k + j * n) for j in range(count)]
    a, b, fitted = _plane(OFFSETS, depth, seen)
    normal = dr.normalize(a * frame.s + b * frame.t - d)
    fallback = ~fitted | ~dr.all(dr.isfinite(normal))
    if dr.any(fallback):
        normal = dr.select(fallback, renderer.gradient_normals(o + d * t, d), normal)
    normal = mi.Vector3f(normal)
    dr.eval(normal)
    return normal


def _plane(offsets, depth, seen) -> tuple:
    """(a, b, whether fitted) of the plane h = c + a u + b v through the probes' points
    (``offsets`` (u, v): the ring's, then the ray's own (0, 0); ``depth`` h: per probe, in march
    steps; ``seen``: which hit): ``_all_hits``', or where it misfits the best-fitting half-ring's
    of those that hit whole (the module's description); not fitted where fewer than three probes
    hit."""
    ring, centre = len(offsets) - 1, len(offsets) - 1
    hit = [dr.select(s, 1.0, 0.0) for s in seen]
    best = None
    for j in range(ring):
        members = [(j + q) % ring for q in range(SECTOR)] + [centre]
        weight = [2.0 * hit[i] if i == centre else hit[i] if i in members else 0.0 for i in range(len(offsets))]
        c, a, b = _least_squares(offsets, depth, weight)
        residual = sum(weight[i] * dr.square(depth[i] - c - a * offsets[i][0] - b * offsets[i][1]) for i in members)
        whole = seen[centre]
        for i in members[:-1]:
            whole = whole & seen[i]
        score = dr.select(whole, residual, dr.inf)
        dr.eval(a, b, score)
        if best is None:
            best = (a, b, score)
        else:
            better = score < best[2]
            best = tuple(dr.select(better, new, old) for new, old in zip((a, b, score), best))
    a, b, score = best
    c0, a0, b0 = _all_hits(offsets, depth, seen)
    count = sum(hit)
    misfit = sum(w * dr.square(h - c0 - a0 * u - b0 * v) for (u, v), h, w in zip(offsets, depth, hit))
    half = dr.isfinite(score) & (misfit > dr.square(CREASE_STEPS) * count)
    return dr.select(half, a, a0), dr.select(half, b, b0), count >= 3


def _all_hits(offsets, depth, seen) -> tuple:
    """(c, a, b) of the plane through every probe that hit, by ``FITS`` passes of iteratively
    reweighted least squares (the module's description)."""
    base = [dr.select(s, 1.0, 0.0) * (2.0 if (u, v) == (0.0, 0.0) else 1.0) for (u, v), s in zip(offsets, seen)]
    weight = base
    for _ in range(FITS):
        c, a, b = _least_squares(offsets, depth, weight)
        dr.eval(c, a, b)
        weight = [w0 / (1.0 + dr.square((h - c - a * u - b * v) / TAU_STEPS))
                  for (u, v), h, w0 in zip(offsets, depth, base)]
    return c, a, b


def _least_squares(offsets, depth, weight) -> tuple:
    """(c, a, b) of the plane h = c + a u + b v that minimises sum_j w_j (h_j - c - a u_j -
    b v_j)^2 over the probes (``offsets`` (u, v), ``depth`` h, ``weight`` w: per probe)."""
    m = [[0.0] * 3 for _ in range(3)]
    rhs = [0.0] * 3
    for (u, v), h, w in zip(offsets, depth, weight):
        row = (1.0, u, v)
        for i in range(3):
            rhs[i] = rhs[i] + w * row[i] * h
            for j in range(3):
                m[i][j] = m[i][j] + w * row[i] * row[j]
    matrix = mi.Matrix3f(*[m[i][j] + (1e-6 if i == j else 0.0) for i in range(3) for j in range(3)])
    c, a, b = dr.rcp(matrix) @ mi.Vector3f(*rhs)
    return c, a, b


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
