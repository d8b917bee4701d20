"""An edge-aware depth smoothness prior (``--depth-smoothness``): where the photos show one even
colour, they do not fix the depth, and a field left to itself puts its surface anywhere the
colour stays consistent (a relit field's normals come from that depth: ``render.normals``).

A step's first 5 P rays are P stencils of five pixels, a centre and its four neighbours one pixel
away (laid out in blocks of P: centres, left, right, up, down), drawn at the same sub-pixel
offset (``draw``). For a plane seen by a pinhole the inverse z-depth q = 1 / z is affine in the
pixel coordinates, so its Laplacian on the stencil,

    L = q_left + q_right + q_up + q_down - 4 q_centre,

is 0 for every plane; z = t (d . f) for a ray's expected distance t = D / O (``compositing``'s
depth and opacity; f the camera's forward axis, d the unit ray). The penalty is Charbonnier's
sqrt(e^2 + eps^2) - eps of e = L z_centre^2 (scene units: a bump of height h on one pixel gives e
~ h), ``EPSILON`` scene units, weighted per stencil by

    w = [every pixel of the stencil opaque] exp(-max_k mean_c |I_k - I_centre| / ``COLOUR_SCALE``),

so that a change of colour (an edge, a crease the light shades) frees the depth (RegNeRF's patch
smoothness, made edge-aware as monocular depth methods are), and the loss adds its weight
times the stencils' mean penalty.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

# Stencils per step: rays // ``PER_RAYS`` (5 of every 16 rays in stencils).
PER_RAYS = 16
EPSILON = 0.005
COLOUR_SCALE = 0.05
OFFSETS = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))
MIN_ALPHA = 0.99


def stencils_for(rays: int) -> int:
    """The stencils of a step of ``rays`` rays."""
    return rays // PER_RAYS


def draw(rng, n_images: int, h: int, w: int):
    """(pixel index, image, continuous position, each (5 P,), blocks of P as the module says)
    of P stencils from ``rng`` (``mi.PCG32`` of P lanes): centres uniform over every image's
    pixels one away from its border, one sub-pixel offset per stencil."""
    p = dr.width(rng.state)
    image = rng.next_uint32_bounded(n_images)
    cx = rng.next_uint32_bounded(w - 2) + 1
    cy = rng.next_uint32_bounded(h - 2) + 1
    jx, jy = rng.next_float32(), rng.next_float32()
    lane = dr.arange(mi.UInt32, 5 * p)
    block, centre = lane // p, lane % p
    dx = dr.gather(mi.Int32, mi.Int32([o[0] for o in OFFSETS]), block)
    dy = dr.gather(mi.Int32, mi.Int32([o[1] for o in OFFSETS]), block)
    image = dr.gather(mi.UInt32, image, centre)
    px = mi.UInt32(mi.Int32(dr.gather(mi.UInt32, cx, centre)) + dx)
    py = mi.UInt32(mi.Int32(dr.gather(mi.UInt32, cy, centre)) + dy)
    pos = mi.Point2f(mi.Float(px) + dr.gather(mi.Float, jx, centre), mi.Float(py) + dr.gather(mi.Float, jy, centre))
    return image * (h * w) + py * w + px, image, pos


def weights(colors, alpha, pixel, stencils: int) -> "mi.Float":
    """(P,) each stencil's weight w (the module's formula) from the images' linear-index
    ``colors`` (``mi.Float``, 3 per pixel) and ``alpha`` (one per pixel) at ``pixel`` (5 P,)."""
    idx = dr.arange(mi.UInt32, stencils)
    centre = dr.gather(mi.Color3f, colors, dr.gather(mi.UInt32, pixel, idx))
    change, opaque = dr.zeros(mi.Float, stencils), dr.full(mi.Bool, True, stencils)
    for k in range(5):
        at = dr.gather(mi.UInt32, pixel, idx + k * stencils)
        diff = dr.abs(dr.gather(mi.Color3f, colors, at) - centre)
        change = dr.maximum(change, (diff.x + diff.y + diff.z) * (1.0 / 3.0))
        opaque &= dr.gather(mi.Float, alpha, at) >= MIN_ALPHA
    return dr.select(opaque, dr.exp(-change / COLOUR_SCALE), 0.0)


def forward_scale(c2w, image, d) -> "mi.Float":
    """d . f per ray: a unit ray's distance times it is its z-depth (f = -the camera's third
    axis, of ``cameras.flatten_poses``' row-major 4x4 matrices)."""
    base = image * 16
    f = -mi.Vector3f(*[dr.gather(mi.Float, c2w, base + k) for k in (2, 6, 10)])
    return dr.dot(d, f)


def penalty(depth, opacity, scale, weight) -> "mi.Float":
    """The stencils' mean weighted penalty (width 1) from the rays' composited ``depth`` D and
    ``opacity`` O (the first 5 P of them the stencils'), their ``scale`` d . f (5 P,) and the
    stencils' ``weight`` (P,)."""
    p = dr.width(weight)
    idx = dr.arange(mi.UInt32, p)
    q = []
    for k in range(5):
        at = idx + k * p
        t = dr.gather(mi.Float, depth, at) / dr.maximum(dr.gather(mi.Float, opacity, at), 1e-3)
        q.append(1.0 / dr.maximum(t * dr.gather(mi.Float, scale, at), 1e-3))
    laplacian = q[1] + q[2] + q[3] + q[4] - 4.0 * q[0]
    e = laplacian * dr.detach(1.0 / dr.square(q[0]))
    return dr.sum(weight * (dr.sqrt(dr.square(e) + EPSILON ** 2) - EPSILON), axis=None) * (1.0 / p)
