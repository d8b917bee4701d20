"""Volume rendering of a field along rays: rays -> samples -> field -> compositing.

``render_rays`` is the one entry shared by the ``nerf`` integrator (through ``mi.render``),
training and the tests; training's step calls its pre-pass parts (``marched_to_stop``,
``shade_packed``) itself, to freeze the loss around them.

Without an occupancy grid every one of the S stratified samples of every ray is evaluated
(the report's method, ``sampler`` + ``compositing.composite``). With one, the rays are
marched through the grid (``march``): only samples in occupied cells exist, packed ray by
ray, and they are composited per ray (``compositing.composite_packed``). Both paths
place the same samples (the grid only removes some), so where the grid is full they
agree exactly, and elsewhere up to the densities of the culled samples.

A field with deferred shading (``field.shading == "deferred"``) is composited in two parts: its
per-sample ``channels`` along each ray like colours, then ``field.shade`` once per ray.

Early termination (with a grid): rays stop once their transmittance falls below
``stop_transmittance``. How the samples are placed and evaluated is a named strategy
(``STRATEGIES``, ``choose_strategy``). A deferred field without gradients is *streamed*:
each wave marches the rays still going on to their next few kept samples
(4 while most rays go on, up to 64 for the few long ones), evaluates them and carries
each ray's compositing state on, so that nothing behind a ray's stopping point is placed
or evaluated (on lego: 8.9 samples per ray, where the march places 24). Otherwise the
whole march is placed, and evaluated in *waves* along the rays (each ray's first 16
samples, the next 32, 64, ...) that skip the rays already opaque. In training (the
*pre-pass*) the densities of all samples are evaluated first, without gradients, and the
full field only in front of the point where each ray becomes opaque (``march.truncate``):
two field evaluations per step keep the number of distinct array sizes, and so of kernel
compilations, small.
"""
from __future__ import annotations

import contextlib
from dataclasses import replace

import drjit as dr
import mitsuba as mi

from . import compositing, march, sampler
from ..fields import mlp
from ..fields import tracks_gradients

STOP_TRANSMITTANCE = 1e-4
MIN_WEIGHT = 1e-4
FIRST_WAVE = 16
# Samples per ray of the streamed waves, the last repeated (measured on lego 400x400: from
# 4 to 8 samples in the first waves the frame time is the same within 5%).
STREAM_WIDTHS = (4, 4, 4, 4, 8, 16, 32, 64)


# How ``render_rays`` renders, by name (``choose_strategy`` picks one where none is named):
#   dense     every bin of every ray evaluated (no grid; the report's method)
#   pre-pass  the march, the densities alone to find where each ray turns opaque, then the
#             field once in front of that point (training's; differentiable)
#   waves     the march, then the field in waves along the rays, skipping opaque rays
#             (differentiable; for fields without deferred shading also without gradients)
#   streamed  marching and evaluating a few samples per ray at a time (deferred fields,
#             without gradients: rendering)
STRATEGIES = ("dense", "pre-pass", "waves", "streamed")


def choose_strategy(field, grid, origin, direction) -> str:
    """The strategy of ``render_rays`` for ``field`` on these rays: dense without a grid,
    streamed for a deferred field when nothing tracks gradients, else waves."""
    if grid is None:
        return "dense"
    if field.shading == "deferred" and not tracks_gradients(field.params, origin, direction):
        return "streamed"
    return "waves"


def render_rays(field, origin, direction, near: float, far: float, samples: int,
                background, jitter_seed=None, jitter_offset=0, grid=None, strategy: str | None = None,
                stop_transmittance: float = STOP_TRANSMITTANCE, t_max=None,
                waves: int = 4) -> compositing.Composited:
    """Render R rays through ``field`` (a ``field.Field``).

    Args:
        origin ``mi.Point3f`` (R,), direction ``mi.Vector3f`` (R,) unit length.
        near, far: distances along the ray bounding the samples (scene units).
        samples: S, stratified samples per ray (bins of (far - near) / S).
        background ``mi.Color3f`` (width 1 or R).
        jitter_seed: None for bin centres, else an int or opaque ``mi.UInt32`` seed for
            the stratified jitter; jitter_offset: index of the first sample in the
            jitter stream (so that chunks of one image draw different numbers).
        grid: an ``OccupancyGrid`` to march through, or None (every sample evaluated).
        strategy: one of ``STRATEGIES``; None: ``choose_strategy``'s.
        stop_transmittance: early termination (0: none).
        t_max: None, or ``mi.Float`` (R,): the field ends at that distance along each ray
            (a surface of the scene); samples at t >= t_max count as empty.
        waves: how many evaluation waves the ``waves`` strategy takes (the last takes the rest).
    Returns:
        ``compositing.Composited`` with per-ray rgb, depth, opacity and ``evaluated``,
        the number of field evaluations (``generated``: the samples placed; ``colored``:
        the evaluations of the colour network).
    """
    strategy = strategy or choose_strategy(field, grid, origin, direction)
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown rendering strategy {strategy!r}; choose one of {', '.join(STRATEGIES)}")
    if (strategy == "dense") != (grid is None):
        raise ValueError(f"the {strategy!r} strategy {'needs an' if grid is None else 'takes no'} occupancy grid")
    if strategy == "dense":
        return _render_dense(field, origin, direction, near, far, samples, background, jitter_seed,
                             jitter_offset, t_max)
    if strategy == "streamed":
        if field.shading != "deferred" or tracks_gradients(field.params, origin, direction):
            raise ValueError("the 'streamed' strategy renders deferred fields without gradients")
        out, evaluated, colored = _deferred_streamed(field, grid, origin, direction, near, far, samples,
                                                     background, jitter_seed, jitter_offset, stop_transmittance,
                                                     t_max)
        generated = evaluated  # every sample placed is evaluated
    elif strategy == "waves":
        s = march.march(grid, origin, direction, near, far, samples, jitter_seed, jitter_offset, t_max)
        generated = s.total
        x, d = sample_points(origin, direction, s)
        if field.shading == "deferred":
            out, evaluated, colored = _deferred_in_waves(field, x, direction, s, waves, stop_transmittance,
                                                         background)
        else:
            sigma, rgb, evaluated, colored = _evaluate_in_waves(field, x, d, s, waves, stop_transmittance)
            out = compositing.composite_packed(sigma, rgb, s, background, stop_transmittance)
    else:  # pre-pass
        s, generated = marched_to_stop(field, grid, origin, direction, near, far, samples, jitter_seed,
                                       jitter_offset, stop_transmittance, t_max)
        x, _ = sample_points(origin, direction, s)
        out = shade_packed(field, x, direction, s, background, stop_transmittance)
        evaluated = s.total
        colored = dr.width(origin) if field.shading == "deferred" else s.total
    out.evaluated, out.generated, out.colored = evaluated, generated, colored
    return out


def shade_packed(field, x, direction, s, background, stop_transmittance=STOP_TRANSMITTANCE,
                 distortion=False) -> compositing.Composited:
    """The field at every packed sample (positions x; padding counts as empty), composited
    per ray (unit directions ``direction`` (R,)): training's forward pass (with gradients,
    where the field has them); with ``distortion`` (True, or the coordinates of
    ``compositing.accumulate_packed``), each ray's distortion too."""
    sigma, values = _sample_values(field, x, lambda: dr.gather(mi.Vector3f, direction, s.ray))
    acc, depth, opacity, *dist = compositing.accumulate_packed(dr.select(s.valid, sigma, 0.0), values, s,
                                                               stop_transmittance, distortion)
    return compositing.Composited(rgb=_ray_color(field, acc, opacity, direction, background), depth=depth,
                                  opacity=opacity, weights=None, distortion=dist[0] if dist else None)


def _sample_values(field, x, sample_directions):
    """(sigma, the values a ray composites) at positions x: a deferred field's ``channels``,
    or the rgb of the others at the directions ``sample_directions()``."""
    if field.shading == "deferred":
        sigma, out = field.geometry(x)
        return sigma, field.channels(out)
    sigma, rgb = field(x, sample_directions())
    return sigma, (rgb[0], rgb[1], rgb[2])


def _ray_color(field, acc, opacity, direction, background):
    """The rays' rgb from their composited values: shaded once per ray (deferred) or the
    composited colour, over the background."""
    rgb = field.shade(acc, opacity, direction) if field.shading == "deferred" else mi.Color3f(*acc)
    return rgb + (1.0 - opacity) * background


def no_phase(name: str):
    """The ``phase`` hook that does nothing (``train.Trainer.step``, ``marched_to_stop``)."""
    return contextlib.nullcontext()


def marched_to_stop(field, grid, origin, direction, near, far, samples, jitter_seed=None, jitter_offset=0,
                    stop_transmittance=STOP_TRANSMITTANCE, t_max=None, phase=None):
    """(packed samples, samples placed): the samples of the grid march (``march.march``)
    in front of the point where each ray's transmittance falls to ``stop_transmittance``
    (0: all of them), found from the field's densities alone, without gradients (training's
    pre-pass: behind that point samples would get no gradient). ``phase``: as
    ``train.Trainer.step``'s, around the march, the pre-pass and the truncation."""
    phase = phase or no_phase
    with phase("march (count, write)"):
        s = march.march(grid, origin, direction, near, far, samples, jitter_seed, jitter_offset, t_max)
    generated = s.total
    if stop_transmittance > 0:
        with phase("density pre-pass (two waves)"), dr.suspend_grad():
            x, _ = sample_points(origin, direction, s)
            sigma = densities_to_stop(field, x, s, stop_transmittance)
        with phase("truncation, repacking"):
            s = march.truncate(s, sigma, stop_transmittance)
    return s, generated


def sample_points(origin, direction, s):
    """(x ``mi.Point3f``, d ``mi.Vector3f``) of samples (``sampler.Samples`` or packed)."""
    d = dr.gather(mi.Vector3f, direction, s.ray)
    return mi.Point3f(dr.gather(mi.Point3f, origin, s.ray) + d * s.t), d


def _render_dense(field, origin, direction, near, far, samples, background, jitter_seed, jitter_offset,
                  t_max=None):
    n_rays = dr.width(origin)
    jitter = None if jitter_seed is None else sampler.uniform_jitter(n_rays * samples, jitter_seed, jitter_offset)
    s = sampler.stratified(n_rays, samples, near, far, jitter)
    x, d = sample_points(origin, direction, s)
    sigma, values = _sample_values(field, x, lambda: d)
    if t_max is not None:
        sigma = dr.select(s.t < dr.gather(mi.Float, t_max, s.ray), sigma, 0.0)
    acc, depth, opacity, w = compositing.accumulate(sigma, values, s.t, s.delta, samples)
    out = compositing.Composited(rgb=_ray_color(field, acc, opacity, direction, background), depth=depth,
                                 opacity=opacity, weights=w)
    out.evaluated = out.generated = n_rays * samples
    out.colored = n_rays if field.shading == "deferred" else n_rays * samples
    return out


def densities_to_stop(field, x, s: march.PackedSamples, stop: float, first: int = FIRST_WAVE):
    """Densities (``mi.Float`` per packed sample, no gradients) of the samples that decide
    where each ray's transmittance falls to ``stop``: every ray's first ``first`` samples,
    and the rest only for rays still above ``stop`` after them. The others stay 0: they lie
    behind the stopping point, which ``march.truncate`` finds the same as with every density
    (on lego, ~85% of the rays are opaque within 16 samples: half the pre-pass's work)."""
    size = dr.width(s.t)
    sigma = dr.zeros(mi.Float, size)
    local = dr.arange(mi.UInt32, size) - dr.gather(mi.UInt32, s.offset, s.ray)

    def evaluate(mask):
        src, valid, count = march.padded_indices(mask)
        if count:
            dr.scatter(sigma, field.density(dr.gather(mi.Point3f, x, src)), src, valid,
                       mode=dr.ReduceMode.NoConflicts)
            dr.eval(sigma)

    evaluate(s.valid & (local < first))
    prefix = replace(s, count=dr.minimum(s.count, dr.opaque(mi.UInt32, first)))
    # A ray goes on when all of its first samples were visited, and it has more.
    more = (compositing.stop_counts(sigma, prefix, stop) == prefix.count) & (s.count > prefix.count)
    evaluate(s.valid & (local >= first) & dr.gather(mi.Bool, more, s.ray))
    return sigma


def _in_waves(s: march.PackedSamples, waves: int, stop: float, sigma, evaluate, buffers) -> int:
    """Evaluate packed samples in waves along the rays, skipping those behind opaque content.

    ``evaluate(src, valid)`` evaluates the samples ``src`` (padded, ``valid``) and scatters
    their densities into ``sigma`` (and whatever else into ``buffers``): the rays whose
    opacity after a wave reached 1 - ``stop`` take no part in the next. Returns the number
    of samples evaluated.
    """
    local = dr.arange(mi.UInt32, dr.width(s.t)) - dr.gather(mi.UInt32, s.offset, s.ray)
    longest = int(dr.max(s.count)[0]) if dr.width(s.count) else 0
    alive = dr.full(mi.Bool, True, dr.width(s.count))
    evaluated, lo = 0, 0
    for w in range(waves):
        if lo >= longest:
            break
        hi = longest if w == waves - 1 else FIRST_WAVE * (2 ** (w + 1) - 1)
        mask = s.valid & (local >= lo) & (local < hi)
        if w > 0:
            mask &= dr.gather(mi.Bool, alive, s.ray)
        src, valid, count = march.padded_indices(mask)
        if count:
            evaluate(src, valid)
            dr.eval(sigma, buffers)  # together: one kernel evaluates the field for all of them
            evaluated += count
        lo = hi
        if lo < longest:
            with dr.suspend_grad():  # which rays go on is a decision, not a differentiable value
                prefix = replace(s, count=dr.minimum(s.count, dr.opaque(mi.UInt32, hi)))
                alive = compositing.accumulate_packed(dr.detach(sigma), (), prefix)[2] < 1.0 - stop
                dr.eval(alive)
    return evaluated


def _scatter(target, value, src, valid):
    # Kept samples are distinct: no two threads write one element.
    dr.scatter(target, value, src, valid, mode=dr.ReduceMode.NoConflicts)


def _evaluate_in_waves(field, x, d, s: march.PackedSamples, waves: int, stop: float):
    """(sigma, rgb, evaluations, colour evaluations) of packed samples, skipping those
    behind opaque content; the colour of a field with ``shading == "sample"`` only where it shows."""
    size = dr.width(s.t)
    sigma, rgb = dr.zeros(mi.Float, size), dr.zeros(mi.Color3f, size)
    two_part = field.shading == "sample"
    geo = [dr.zeros(mi.Float, size) for _ in range(1 + field.n_channels)] if two_part else []

    def evaluate(src, valid):
        xk = dr.gather(mi.Point3f, x, src)
        if two_part:
            sig_k, geo_k = field.geometry(xk)
            for row, buf in enumerate(geo):
                _scatter(buf, mlp.row(geo_k, row), src, valid)
        else:
            sig_k, rgb_k = field(xk, dr.gather(mi.Vector3f, d, src))
            _scatter(rgb, rgb_k, src, valid)
        _scatter(sigma, sig_k, src, valid)

    evaluated = colored = _in_waves(s, waves, stop, sigma, evaluate, [rgb] + geo)
    if two_part:
        # A sample of weight below MIN_WEIGHT changes its pixel by less than that: its colour
        # (the larger part of the field) is left at zero.
        shows = s.valid & (compositing.packed_weights(sigma, s, stop) > MIN_WEIGHT)
        src, valid, colored = march.padded_indices(shows)
        if colored:
            features = [dr.gather(mi.Float, buf, src) for buf in geo]  # rows, as geometry gives them
            _scatter(rgb, field.color(features, dr.gather(mi.Vector3f, d, src)), src, valid)
    return sigma, rgb, evaluated, colored


def _deferred_in_waves(field, x, direction, s: march.PackedSamples, waves: int, stop: float, background):
    """(composited rays, evaluations, rays shaded) of a deferred field: its geometry in
    waves along the rays (as ``_evaluate_in_waves``), the channels composited, then the
    colour network once for every ray that has content (the others show the background)."""
    size = dr.width(s.t)
    sigma = dr.zeros(mi.Float, size)
    channels = [dr.zeros(mi.Float, size) for _ in range(field.n_channels)]

    def evaluate(src, valid):
        sig_k, out_k = field.geometry(dr.gather(mi.Point3f, x, src))
        for buf, v in zip(channels, field.channels(out_k)):
            _scatter(buf, v, src, valid)
        _scatter(sigma, sig_k, src, valid)

    evaluated = _in_waves(s, waves, stop, sigma, evaluate, channels)
    acc, depth, opacity = compositing.accumulate_packed(sigma, tuple(channels), s, stop)
    rgb, shaded = _shade_rays(field, acc, opacity, direction, background)
    return compositing.Composited(rgb=rgb, depth=depth, opacity=opacity, weights=None), evaluated, shaded


def _shade_rays(field, acc, opacity, direction, background):
    """(rgb, rays shaded) of a deferred field's composited rays: the colour network for
    every ray with content (the others show the background alone)."""
    rgb = (1.0 - opacity) * background
    src, valid, shaded = march.padded_indices(dr.detach(opacity) > 0.0)
    if shaded:
        rgb_k = field.shade(tuple(dr.gather(mi.Float, a, src) for a in acc), dr.gather(mi.Float, opacity, src),
                            dr.gather(mi.Vector3f, direction, src))
        lit = dr.zeros(mi.Color3f, dr.width(opacity))
        _scatter(lit, rgb_k, src, valid)
        rgb += lit
    return rgb, shaded


def _wave_width(wave: int) -> int:
    """Samples per ray of streamed wave ``wave`` (0, 1, ...): ``STREAM_WIDTHS``, the last
    one repeated."""
    return STREAM_WIDTHS[min(wave, len(STREAM_WIDTHS) - 1)]


def _deferred_streamed(field, grid, origin, direction, near, far, samples, background, jitter_seed,
                       jitter_offset, stop, t_max):
    """(composited rays, evaluations, rays shaded) of a deferred field, marched and
    evaluated a few samples at a time (rendering: nothing tracks gradients).

    Each wave marches the rays still going on to their next ``_wave_width`` kept samples
    (``march.advance``), evaluates the geometry there, and carries each ray's compositing
    state on (``compositing.continue_packed``); rays that became opaque or left the grid
    drop out. The samples, their order and the arithmetic are those of ``march.march`` and
    ``compositing.accumulate_packed``, so the image is the one ``_deferred_in_waves``
    renders, but no sample behind a ray's stopping point is placed or evaluated (the
    Instant-NGP renderer's compacted marching)."""
    n_rays = dr.width(origin)
    zeros = lambda n: dr.zeros(mi.Float, n)  # noqa: E731
    n_ch = field.n_channels
    tau_out, acc_out, depth_out = zeros(n_rays), [zeros(n_rays) for _ in range(n_ch)], zeros(n_rays)
    first, last = march.bins(grid, origin, direction, near, far, samples, t_max)
    alive = dr.compress(first < last)
    n_first = dr.width(alive)
    k, last = dr.gather(mi.UInt32, first, alive), dr.gather(mi.UInt32, last, alive)
    state = (zeros(n_first), tuple(zeros(n_first) for _ in range(n_ch)), zeros(n_first))
    evaluated = wave = 0
    with dr.suspend_grad():
        while dr.width(alive):
            o, d = dr.gather(mi.Point3f, origin, alive), dr.gather(mi.Vector3f, direction, alive)
            t_end = None if t_max is None else dr.gather(mi.Float, t_max, alive)
            s, k = march.advance(grid, o, d, alive, k, last, near, far, samples,
                                 _wave_width(wave), jitter_seed, jitter_offset, t_end)
            sigma, channels = zeros(dr.width(s.t)), [zeros(dr.width(s.t)) for _ in range(n_ch)]
            src, valid, count = march.padded_indices(s.valid)
            if count:
                ray = dr.gather(mi.UInt32, s.ray, src)
                x = dr.gather(mi.Point3f, o, ray) + dr.gather(mi.Vector3f, d, ray) * dr.gather(mi.Float, s.t, src)
                sig_k, values = field.sampled(x)
                for buf, v in zip(channels, values):
                    _scatter(buf, v, src, valid)
                _scatter(sigma, sig_k, src, valid)
                dr.eval(sigma, channels)
                evaluated += count
            state = compositing.continue_packed(sigma, channels, s, stop, state)
            tau, acc, depth = state
            for out, v in zip([tau_out, *acc_out, depth_out], [tau, *acc, depth]):
                dr.scatter(out, v, alive)
            keep = dr.compress((k < last) & (dr.exp(-tau) > stop))
            alive, k, last = (dr.gather(mi.UInt32, a, keep) for a in (alive, k, last))
            state = (dr.gather(mi.Float, tau, keep), tuple(dr.gather(mi.Float, a, keep) for a in acc),
                     dr.gather(mi.Float, depth, keep))
            dr.eval(alive, k, last, state, tau_out, acc_out, depth_out)
            wave += 1
    opacity = 1.0 - dr.exp(-tau_out)
    rgb, shaded = _shade_rays(field, acc_out, opacity, direction, background)
    return compositing.Composited(rgb=rgb, depth=depth_out, opacity=opacity, weights=None), evaluated, shaded
