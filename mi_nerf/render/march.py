"""Samples along rays that only lie in occupied cells of an occupancy grid (ray marching).

The samples are the stratified samples of ``sampler.stratified`` (S bins of width
dt = (far - near) / S between near and far, one sample per bin, at the bin centre or
jittered in it), less those whose position falls outside the grid's box or in an empty
cell. Instead of S slots per ray they are stored *packed*: the kept samples of ray r
are the contiguous entries ``offset[r] .. offset[r] + count[r] - 1``, in order along the
ray, so that memory and work follow the content of the scene, not the ray count.

Each ray is marched in a loop (``dr.while_loop``, one lane per ray) from the first bin
that meets the box to the last: at a bin, the sample's cell is looked up; an empty cell
is left at once, jumping to the first bin that may lie beyond it (the exit distance of
the cell along the ray, the DDA step of Instant-NGP and nerfacc), and an empty cell of
an empty block of 4^3 cells leaves the block (on lego: 37 instead of 97 such steps per
ray across the box). Rays that miss the box cost a box intersection. ``march`` marches
twice: once to count the kept samples of every ray (their exclusive prefix sum, exact in
integers, gives the offsets), then to write them. Rendering instead ``advance``s the rays
a few kept samples at a time, and stops marching a ray once it is opaque.

Jitter: sample k of ray r is jittered by element ``jitter_offset + r * S + k`` of
the stream of ``sampler.jitter``, so that with a full grid the marched samples are
exactly the dense ones (tests compare the two paths on that).

Through a contracted grid (``OccupancyGrid.contract``) the bins are those of
``spacing.Spacing``: evenly in t inside the inner box, where the cells are the world's and
the march leaps as above, and evenly in disparity beyond it out to infinity, where it steps
bin by bin (a warped cell is no box in the world); each sample then has its own interval
delta, and ray r's jitter stream starts at r * ``spacing.CONTRACTED_STRIDE`` * S.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

from ..fields.contraction import norm_inf
from .compositing import stop_counts
from .sampler import jitter
from .spacing import Spacing, box_interval  # noqa: F401 (box_interval: the march's box test, re-exported)

# A jump to a cell's exit stops this many bins short of it, so that rounding in the exit
# distance can never skip a sample of the next cell (it only costs a look-up).
_EXIT_MARGIN = 1e-3
# Cells per side of the occupancy blocks the march leaps over when empty
# (``OccupancyGrid.blocks``).
BLOCK = 4


def bucket(n: int) -> int:
    """The padded size for n samples: 2^k * (1, 1.25, 1.5, 1.75), at least 1024.

    At most 25% (on average ~10%) of the entries are padding, and a training run meets
    only a few dozen distinct sizes: Dr.Jit compiles kernels anew for every new array
    size, and the number of kept samples changes with every batch.
    """
    if n <= 1024:
        return 1024
    step = 1 << (n.bit_length() - 3)
    return -(-n // step) * step


def padded_indices(mask):
    """(indices of the True entries of ``mask``, padded to ``bucket`` size with index 0;
    the valid mask of the padded array; the count)."""
    idx = dr.compress(mask)
    count = dr.width(idx)
    size = bucket(count)
    valid = dr.arange(mi.UInt32, size) < dr.opaque(mi.UInt32, count)  # opaque: a literal would recompile
    if not count:
        return dr.zeros(mi.UInt32, size), valid, 0
    return dr.gather(mi.UInt32, idx, dr.arange(mi.UInt32, size), valid), valid, count


@dataclass
class PackedSamples:
    """Kept samples of R rays, packed ray by ray (N kept, padded to ``size`` >= N)."""
    t: "mi.Float"        # (size,) distance along the ray
    delta: "mi.Float"    # (size,) the sample's interval: the bin width dt, or its own where
                         # contracted (0 in padding)
    ray: "mi.UInt32"     # (size,) ray of each sample (0 in padding)
    valid: "mi.Bool"     # (size,) False in padding
    offset: "mi.UInt32"  # (R,) first sample of each ray
    count: "mi.UInt32"   # (R,) kept samples of each ray
    total: int           # N


def bins(grid, origin, direction, near: float, far: float, steps: int, t_max=None):
    """(first, last) ``mi.UInt32`` (R,): each ray's bins [first, last) that may meet the
    grid's box (and lie in front of ``t_max``); first == last for a ray that misses it.
    Through a contracted grid: from ``near`` to the end of the bins (``spacing``)."""
    spacing = Spacing(grid, origin, direction, near, far, steps)
    if spacing.contract:
        t_in, t_out = mi.Float(near) + dr.zeros(mi.Float, dr.width(origin)), mi.Float(dr.inf)
    else:
        t_in, t_out = box_interval(mi.Point3f(origin), mi.Vector3f(direction), grid.bound)
    if t_max is not None:
        t_out = dr.minimum(t_out, t_max)
    return spacing.bins(t_in, t_out)


def _stepper(grid, o, d, ray_id, near: float, far: float, steps: int, jitter_seed, jitter_offset, t_max):
    """step(k) -> (is the sample of bin k kept, its distance t, its interval delta, the next
    bin to look at), for rays ``o``, ``d`` (R,) whose indices in the jitter stream are ``ray_id``."""
    spacing = Spacing(grid, o, d, near, far, steps)
    g = grid.resolution
    cell_size = 2.0 * grid.extent / g
    inv_d = dr.rcp(d)
    occupied = grid.occupied
    b, n_b = BLOCK, -(-g // BLOCK)
    blocks = grid.blocks(b)

    def step(k):
        u = 0.5 if jitter_seed is None else jitter(jitter_seed, jitter_offset + ray_id * spacing.stride + k)
        t, delta = spacing.sample(k, u)
        x = o + d * t
        c, inside = grid.cell_coords(x)
        keep = inside & dr.gather(mi.Bool, occupied, grid.index(c), inside)
        # Where cells are boxes in the world (everywhere, or a contracted grid's inner box),
        # an empty cell is left at its exit, and an empty cell in an empty block leaves the block.
        boxed = inside & ~keep
        if spacing.contract:
            boxed &= norm_inf(x) < grid.bound
        cb = c // b
        leap = boxed & ~dr.gather(mi.Bool, blocks, mi.UInt32((cb.z * n_b + cb.y) * n_b + cb.x), boxed)
        if t_max is not None:
            keep &= t < t_max
        # Exit of the cell (or block) holding x: the nearest of its three far faces.
        lo, span = dr.select(leap, cb * b, c), dr.select(leap, b, 1)
        face = mi.Vector3f(lo + dr.select(d > 0.0, span, 0)) * cell_size - grid.extent
        t_face = dr.select(d == 0.0, dr.inf, (face - o) * inv_d)
        jump = mi.UInt32(dr.clip(dr.floor(spacing.bin_of(dr.min(t_face)) - _EXIT_MARGIN), 0.0, 1e9))
        nxt = dr.select(boxed, dr.maximum(jump, k + 1), k + 1)
        return keep, t, delta, nxt

    return step


def march(grid, origin, direction, near: float, far: float, steps: int, jitter_seed=None,
          jitter_offset=0, t_max=None) -> PackedSamples:
    """Packed samples of R rays (``mi.Point3f`` / unit ``mi.Vector3f``) through ``grid``.

    Args:
        grid: an ``occupancy.OccupancyGrid``.
        near, far: the sampling range (scene units); steps: S, bins over [near, far].
        jitter_seed: None for bin centres, else an int or opaque ``mi.UInt32`` seed.
        jitter_offset: index of ray 0's first sample in the jitter stream.
        t_max: None, or ``mi.Float`` (R,): each ray keeps only samples at t < t_max (the
            first surface of a scene in front of the field's content).
    """
    n_rays = dr.width(origin)
    dt = (far - near) / steps
    first, last = bins(grid, origin, direction, near, far, steps, t_max)
    ray_id = dr.arange(mi.UInt32, n_rays)
    step = _stepper(grid, mi.Point3f(origin), mi.Vector3f(direction), ray_id, near, far, steps, jitter_seed,
                    jitter_offset, t_max)

    def count_body(k, n):
        keep, _, _, nxt = step(k)
        return nxt, dr.select(keep, n + 1, n)

    with dr.suspend_grad():
        _, count = dr.while_loop((mi.UInt32(first), dr.zeros(mi.UInt32, n_rays)),
                                 lambda k, n: k < last, count_body, label="march_count")
        offset = dr.prefix_sum(count)  # exclusive
        dr.eval(count, offset)
        total = int(dr.sum(count)[0]) if n_rays else 0
        size = bucket(total)
        t = dr.zeros(mi.Float, size)
        ray = dr.zeros(mi.UInt32, size)
        contract = grid.contract
        delta = dr.zeros(mi.Float, size)

        def write_body(k, j):
            keep, t_k, delta_k, nxt = step(k)
            dr.scatter(t, t_k, offset + j, keep)
            dr.scatter(ray, ray_id, offset + j, keep)
            if contract:
                dr.scatter(delta, delta_k, offset + j, keep)
            return nxt, dr.select(keep, j + 1, j)

        dr.while_loop((mi.UInt32(first), dr.zeros(mi.UInt32, n_rays)),
                      lambda k, j: k < last, write_body, label="march_write")
        valid = dr.arange(mi.UInt32, size) < dr.opaque(mi.UInt32, total)
        if not contract:
            delta = dr.select(valid, mi.Float(dt), 0.0)
        dr.eval(t, ray, delta, valid)
    return PackedSamples(t=t, delta=delta, ray=ray, valid=valid, offset=offset, count=count, total=total)


def advance(grid, origin, direction, ray_id, k, last, near: float, far: float, steps: int, width: int,
            jitter_seed=None, jitter_offset=0, t_max=None):
    """The next (up to) ``width`` kept samples of R rays, marched on from bin ``k``: the
    samples ``march`` would keep, a few at a time (rendering, which stops a ray once it is
    opaque and so never marches behind that point).

    Args: origin, direction (R,) of the rays, ``ray_id`` ``mi.UInt32`` (R,) their indices
    among the rays ``march`` would be given (the jitter stream's); k, last ``mi.UInt32``
    (R,): the next bin to look at and the end (``bins``); t_max None or (R,); the rest as
    ``march``.
    Returns: (samples ``PackedSamples``: ray r's at r * width + 0 .. count[r] - 1, in
    padded slots of ``width``; the next bin of each ray, >= ``last`` once it has no more).
    """
    n_rays = dr.width(ray_id)
    step = _stepper(grid, mi.Point3f(origin), mi.Vector3f(direction), ray_id, near, far, steps, jitter_seed,
                    jitter_offset, t_max)
    size = n_rays * width
    with dr.suspend_grad():
        t = dr.zeros(mi.Float, size)
        offset = dr.arange(mi.UInt32, n_rays) * width
        contract = grid.contract
        delta = dr.zeros(mi.Float, size)

        def body(k, n):
            keep, t_k, delta_k, nxt = step(k)
            dr.scatter(t, t_k, offset + n, keep)
            if contract:
                dr.scatter(delta, delta_k, offset + n, keep)
            return nxt, dr.select(keep, n + 1, n)

        k, count = dr.while_loop((mi.UInt32(k), dr.zeros(mi.UInt32, n_rays)),
                                 lambda k, n: (k < last) & (n < width), body, label="march_advance")
        slot = dr.arange(mi.UInt32, size)
        ray = slot // width
        valid = slot - ray * width < dr.gather(mi.UInt32, count, ray)
        delta = dr.select(valid, delta if contract else mi.Float((far - near) / steps), 0.0)
        dr.eval(t, k, count, delta)
        total = int(dr.sum(count)[0]) if n_rays else 0
    return PackedSamples(t=t, delta=delta, ray=ray, valid=valid, offset=offset, count=count, total=total), k


def truncate(s: PackedSamples, sigma, stop: float) -> PackedSamples:
    """The samples of ``s`` in front of the point where each ray's transmittance falls to
    ``stop``, repacked: sample i of a ray stays while T_i = exp(-sum_{j<i} sigma_j delta_j)
    > stop (as ``compositing.composite_packed`` stops).

    ``sigma`` (``mi.Float`` per packed sample, not differentiated) is typically the field's
    density alone, which costs a fraction of a full evaluation: in training the samples
    behind opaque content are then never evaluated with gradients (they would get none).
    """
    with dr.suspend_grad():
        keep = stop_counts(sigma, s, stop)
        local = dr.arange(mi.UInt32, dr.width(s.t)) - dr.gather(mi.UInt32, s.offset, s.ray)
        src, valid, total = padded_indices(s.valid & (local < dr.gather(mi.UInt32, keep, s.ray)))
        out = PackedSamples(t=dr.gather(mi.Float, s.t, src, valid), delta=dr.gather(mi.Float, s.delta, src, valid),
                            ray=dr.gather(mi.UInt32, s.ray, src, valid), valid=valid,
                            offset=dr.prefix_sum(keep), count=keep, total=total)
        dr.eval(out.t, out.delta, out.ray, out.valid, out.offset, out.count)
    return out
