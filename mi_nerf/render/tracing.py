"""A field rendered along Mitsuba's camera rays: the work of the ``nerf`` integrator.

``camera_rays`` makes one ray per pixel sample from a Mitsuba sensor (from the camera
centre, as NeRF counts t), ``surfaces_behind`` asks a nested integrator what lies behind the
field along each ray, ``FieldRenderer.trace`` renders the field along the rays chunk by
chunk (``volume.render_rays``) in the field's frame (``placement``), composited over the
background in sRGB and returned as linear radiance, and ``develop`` splats the result on
a film. With an adjoint, ``trace`` backpropagates chunk by chunk instead, so memory stays
bounded for any image size.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr
import mitsuba as mi
import numpy as np

from . import flight, march, occupancy, volume
from .normals import LIFT_STEPS, probe as probe_normals
from .placement import Placement, box_steps
from .srgb import linear_to_srgb, srgb_to_linear
from ..errors import InputError

AOVS = ("depth", "opacity", "albedo", "normals")
# The AOVs of three channels (the others have one).
VECTOR_AOVS = ("albedo", "normals")


def camera_rays(sensor, sampler, jitter: bool):
    """One ray per pixel sample: jittered in the pixel (``jitter``) or at its centre.

    Returns (rays from the camera centre, weights, film positions, clip: the distance
    from the centre to where Mitsuba's ray starts, on the near-clip plane).
    """
    film = sensor.film()
    size = film.crop_size()
    spp = sampler.sample_count()
    idx = dr.arange(mi.UInt32, dr.prod(size) * spp) // spp
    pos = mi.Vector2u(idx % size[0], idx // size[0])
    offset = sampler.next_2d() if jitter else mi.Vector2f(0.5)
    pos_f = mi.Vector2f(pos) + offset
    scale = dr.rcp(mi.ScalarVector2f(size))
    ray, weight = sensor.sample_ray(time=0.0, sample1=0.0, sample2=pos_f * scale, sample3=mi.Vector2f(0.5))
    clip = mi.Float(0.0)
    if hasattr(sensor, "near_clip"):
        # Mitsuba starts camera rays on the near-clip plane; NeRF's t counts from the
        # camera centre, so step back to it (near_clip / cos of the angle to the axis).
        forward = dr.normalize(sensor.world_transform() @ mi.Vector3f(0, 0, 1))
        clip = sensor.near_clip() / dr.dot(ray.d, forward)
        ray.o -= ray.d * clip
    pos_splat = mi.Vector2f(pos) + mi.Vector2f(film.crop_offset())
    return ray, weight, pos_splat if film.rfilter().is_box_filter() else pos_splat + offset, clip


def surfaces_behind(scene, surfaces, sampler, ray, clip):
    """What lies behind the field along each ray, from the sampling integrator ``surfaces``:
    (distance of the first shape from the camera centre, inf where none; its radiance as an
    sRGB background)."""
    start = mi.Ray3f(ray.o + ray.d * clip, ray.d, ray.time, ray.wavelengths)
    hit = scene.ray_intersect(start)
    t_hit = dr.select(hit.is_valid(), hit.t + clip, dr.inf)
    radiance = surfaces.sample(scene, sampler, mi.RayDifferential3f(start), None, True)[0]
    background = linear_to_srgb(mi.Color3f(radiance))
    dr.eval(t_hit, background)
    return t_hit, background


def aov_channels(aovs) -> list:
    """The film channels of the AOVs ``aovs`` (names in ``AOVS``): one per scalar AOV, and
    name.R/.G/.B for the albedo, name.X/.Y/.Z for the normals."""
    suffixes = {"albedo": ".R .G .B", "normals": ".X .Y .Z"}
    return [a + s for a in aovs for s in (suffixes[a].split() if a in suffixes else [""])]


def develop(film, pos, weight, radiance, depth, opacity, aovs, opaque: bool = False, surface=None):
    """The film's image of the rays' radiance (weighted), alpha (the opacity, or 1 where
    ``opaque``: a scene behind the field) and the ``aovs`` (names in ``AOVS``; ``surface``:
    the (albedo, normal) of ``FieldRenderer.surface_aovs``, where they are asked for),
    splatted at ``pos``."""
    block = film.create_block()
    zero3 = [0.0, 0.0, 0.0]
    values_of = {"depth": [depth], "opacity": [opacity],
                 "albedo": list(surface[0]) if surface is not None else zero3,
                 "normals": list(surface[1]) if surface is not None else zero3}
    rgb = radiance * weight
    # The channels of an RGB film's block, in Mitsuba's order: R, G, B, [A,] W, the AOVs
    # (Mitsuba's ADIntegrator writes them so, in a private helper). The variants are RGB
    # (plugins.variant.SUPPORTED_VARIANTS); films that lay out their own channels are refused.
    if mi.has_flag(film.flags(), mi.FilmFlags.Special):
        raise InputError(f"the nerf integrator renders into RGB films such as hdrfilm, not {film}")
    alpha = [1.0 if opaque else opacity] if mi.has_flag(film.flags(), mi.FilmFlags.Alpha) else []
    values = [rgb.x, rgb.y, rgb.z, *alpha, 1.0, *[v for a in aovs for v in values_of[a]]]
    block.put(pos, [v + dr.zeros(mi.Float, dr.width(pos)) for v in values])
    film.put_block(block)
    return film.develop()


@dataclass
class FieldRenderer:
    """How a field is rendered along rays: the field and its occupancy grid (or None), the
    march's ``samples`` steps over [near, far] (the trained step, ``step``; every ray samples
    the box wherever it crosses it: ``field_rays``), the field's ``placement`` in the scene (or
    None: the scene's coordinates are the field's), ``jitter`` (jittered samples, seeded by
    the render's seed), ``chunk`` (bins per pass; None: ``chunk_size``'s default) and the
    ``background`` (an rgb, or "environment": the scene's environment emitter); ``whole``: a
    contracted field's camera rays march as in training, from near to infinity (its horizon
    and sky), not only through its (inner) box; ``materials``: the field's learned
    ``fields.material.MaterialField`` (the lit field's albedo), or None; ``crop``: (lo, hi),
    each (3,), a box in the scene's coordinates outside which the field is not sampled (a
    viewer's crop box; a contracted field is then its inner box), or None.

    ``generated``, ``evaluated`` and ``colored`` count, of the last ``trace``, the samples
    placed, the field evaluations and the colour network's evaluations (per sample, or per
    ray for deferred shading)."""
    field: object
    grid: object
    samples: int
    near: float
    far: float
    placement: Placement | None = None
    jitter: bool = False
    chunk: int | None = None
    background: object = (1.0, 1.0, 1.0)
    whole: bool = False
    materials: object = None
    crop: tuple | None = None
    generated: int = 0
    evaluated: int = 0
    colored: int = 0

    @property
    def step(self) -> float:
        """The march's step dt = (far - near) / samples, field units."""
        return (self.far - self.near) / self.samples

    def chunk_size(self, gradients: bool) -> int:
        """Bins per pass: ``chunk``, or 2^18 for the classic field; for the hash field 2^26,
        and 2^24 in passes with gradients (its march keeps only the samples in occupied
        cells, and rendering holds a few per ray at a time; larger passes launch fewer
        kernels)."""
        if self.chunk is not None:
            return self.chunk
        if self.field.kind != "hash":
            return 1 << 18
        return 1 << 24 if gradients else 1 << 26

    def background_of(self, scene, direction):
        """The sRGB background of rays of unit ``direction``."""
        if isinstance(self.background, str):
            env = scene.environment()
            if env is None:
                raise InputError("nerf integrator: background='environment', but the scene has no environment emitter")
            si = dr.zeros(mi.SurfaceInteraction3f, dr.width(direction))
            si.wi = -direction
            return linear_to_srgb(mi.Color3f(env.eval(si)))
        return mi.Color3f(self.background)

    def trace(self, scene, ray, seed=0, adjoint=None, behind=None, copies: int = 1):
        """Render all rays in chunks of ``chunk_size`` bins: (linear radiance, depth, opacity).

        ``behind``: what ``surfaces_behind`` found (the field ends at the first shape, whose
        radiance is the background), or None. ``copies``: the rays come in runs of that many
        identical ones (the samples of a pixel without jitter): the field is traced once per
        run, and only the background (a nested path tracer's noisy radiance) differs within
        one. With ``adjoint`` (gradients of the three outputs per ray), backpropagates each
        chunk into the field parameters instead and returns None.
        """
        n = dr.width(ray.o)
        first = dr.arange(mi.UInt32, n // copies) * copies
        o, d = dr.gather(mi.Point3f, ray.o, first), dr.gather(mi.Vector3f, ray.d, first)
        rays = self.field_rays(o, d, None if behind is None else dr.gather(mi.Float, behind[0], first))
        per_chunk = max(1, self.chunk_size(adjoint is not None) // rays["steps"])
        seed = dr.opaque(mi.UInt32, int(seed) & 0xFFFFFFFF)
        outs = None if adjoint else [dr.zeros(mi.Color3f, n), dr.zeros(mi.Float, n), dr.zeros(mi.Float, n)]
        self.generated = self.evaluated = self.colored = 0
        for start in range(0, n // copies, per_chunk):
            m = min(per_chunk, n // copies - start)
            values, each = self._chunk(scene, rays, d, start, m, copies, seed, behind, adjoint is not None)
            if adjoint is not None:
                with dr.resume_grad():
                    dr.eval(values)  # forward first, not recomputed inside the backward kernels
                    da = [dr.gather(type(a), a, each) for a in adjoint]
                    dr.backward_from(dr.sum(dr.dot(values[0], da[0]) + values[1] * da[1] + values[2] * da[2]))
                continue
            for buf, value in zip(outs, values):
                dr.scatter(buf, value, each)
            dr.eval(outs)
        return outs

    def _chunk(self, scene, rays, d, start: int, m: int, copies: int, seed, behind, gradients: bool):
        """The (linear radiance, depth, opacity) of the ``m`` distinct rays from ``start``, each
        repeated ``copies`` times, and the indices of those copies among all rays."""
        steps = rays["steps"]
        idx = dr.arange(mi.UInt32, m) + dr.opaque(mi.UInt32, start)
        take = {k: (v if isinstance(v, (int, float)) else dr.gather(type(v), v, idx)) for k, v in rays.items()}
        # Behind a scene, the background differs per copy: composite over black here
        # and add T * background per copy below (the same sum as compositing does).
        background = self.background_of(scene, dr.gather(mi.Vector3f, d, idx)) if behind is None else 0.0
        with dr.resume_grad(when=gradients):
            out = volume.render_rays(self.field, take["o"], take["d"], take["near"], take["far"], steps,
                                     mi.Color3f(background), seed if self.jitter else None,
                                     # (the jitter stream's index wraps: a big frame of a capture passes 2^32)
                                     dr.opaque(mi.UInt32, (start * steps) & 0xFFFFFFFF), grid=self.grid,
                                     t_max=take.get("t_max"))
            self.evaluated += out.evaluated
            self.generated += out.generated
            self.colored += out.colored
            rgb, depth, opacity = out.rgb, out.depth, out.opacity
            depth = (take["start"] * opacity + depth) / take["scale"]  # scene units, from the centre
            each = dr.arange(mi.UInt32, m * copies) + dr.opaque(mi.UInt32, start * copies)
            if copies > 1:
                run = dr.arange(mi.UInt32, m * copies) // copies
                rgb, depth, opacity = (dr.gather(type(v), v, run) for v in (rgb, depth, opacity))
            if behind is not None:
                rgb = rgb + (1.0 - opacity) * dr.gather(mi.Color3f, behind[1], each)
            return (srgb_to_linear(rgb), depth, opacity), each

    def transmittance(self, o, d, t_end):
        """exp(-integral of sigma) along rays from ``o`` in unit directions ``d`` over [0,
        ``t_end``] (scene units; a negative ``t_end``: no field, 1): from the field's densities
        alone, through the occupancy grid (``flight.optical_depth``; without one, every bin of
        the box), each ray ending once it is below the rendering's stopping transmittance. No
        gradients."""
        rays = self.field_rays(o, d, t_end)
        tau, _, _ = flight.optical_depth(self.field, self._grid_or_full(), rays["o"], rays["d"], rays["near"],
                                         rays["far"], rays["steps"], -math.log(volume.STOP_TRANSMITTANCE),
                                         t_max=rays.get("t_max"))
        return dr.exp(-tau)

    def _grid_or_full(self):
        """The occupancy grid, or one with every cell occupied."""
        return self.grid if self.grid is not None else occupancy.OccupancyGrid(
            self.field.bound, occupancy.CONTRACTED_MULTIPLE if self.field.contract else march.BLOCK,
            contract=self.field.contract)

    def flight(self, o, d, t_end, target, seed=0):
        """Where rays from ``o`` in unit directions ``d`` over [0, ``t_end``] (scene units;
        negative: no field) reach the optical depth ``target`` (a float or ``mi.Float``) at a
        marched sample (``flight.optical_depth``, jittered with ``seed`` where the renderer
        jitters): (``mi.Bool`` reached, that sample's distance in scene units from ``o``, the
        rays in the field's frame (``field_rays``), the same distance in their field units)."""
        rays = self.field_rays(o, d, t_end)
        jitter = dr.opaque(mi.UInt32, int(seed) & 0xFFFFFFFF) if self.jitter else None
        _, hit, t_field = flight.optical_depth(self.field, self._grid_or_full(), rays["o"], rays["d"], rays["near"],
                                               rays["far"], rays["steps"], target, jitter, rays.get("t_max"))
        return hit, (rays["start"] + t_field) / rays["scale"], rays, t_field

    def scatter(self, o, d, t_end, u, seed=0, normals: bool = False):
        """Free-flight sampling through the field (the ``lit`` appearance): along rays from
        ``o`` in unit directions ``d`` over [0, ``t_end``] (scene units; negative: no field),
        with ``u`` uniform per ray, (``mi.Bool``: the ray scatters in the field; ``mi.Float``:
        where, in scene units from ``o``; ``mi.Color3f``, ``mi.Float``: the albedo and the clear
        coat's weight there, ``surface``). A ray scatters at its marched sample i with
        probability T_i alpha_i (``flight.optical_depth`` with the target -log(1 - u)), at the
        sample's point, and passes with probability T (within ``volume.STOP_TRANSMITTANCE``: an
        opaque ray always scatters). Densities and the choice carry no gradients; the albedo
        does (where AD is on). Without an occupancy grid the march visits every bin of the box.
        With ``normals``, two more: the world's unit shading normal there (``normals.probe``),
        facing the ray, and ``normals.LIFT_STEPS`` march steps of (far - near) / samples in
        scene units (the offset that takes a point of a dense field's surface out of it)."""
        target = dr.minimum(-dr.log(1.0 - u), -math.log(volume.STOP_TRANSMITTANCE))
        hit, _, rays, t_field = self.flight(o, d, t_end, target, seed)
        # The field at the scattering points only (padded as the march pads, for stable sizes).
        src, valid, _ = march.padded_indices(hit)
        x = dr.gather(mi.Point3f, mi.Point3f(rays["o"] + rays["d"] * t_field), src)
        albedo, coat = dr.zeros(mi.Color3f, dr.width(hit)), dr.zeros(mi.Float, dr.width(hit))
        a_k, coat_k = self.surface(x, dr.gather(mi.Vector3f, rays["d"], src))
        dr.scatter(albedo, a_k, src, valid)
        dr.scatter(coat, coat_k, src, valid)
        out = (hit, (rays["start"] + t_field) / rays["scale"], albedo, coat)
        if not normals:
            return out
        normal = dr.zeros(mi.Vector3f, dr.width(hit))
        dr.scatter(normal, probe_normals(self, dr.gather(mi.Point3f, o, src), dr.gather(mi.Vector3f, d, src),
                                         dr.gather(mi.Float, out[1], src)), src, valid)
        return (*out, normal, LIFT_STEPS * self.step / rays["scale"])

    def surface(self, x, d):
        """(albedo ``mi.Color3f``, linear; clear coat weight ``mi.Float``) of the lit field at
        field points ``x`` seen along field directions ``d``: the learned materials' where
        there are some, else the photographed colour read as an albedo and no coat (baked:
        the capture's shading is in it)."""
        if self.materials is not None:
            return self.materials.evaluate(x)
        _, rgb = self.field(x, d)
        return srgb_to_linear(dr.clip(mi.Color3f(rgb), 0.0, 1.0)), dr.zeros(mi.Float, dr.width(x))

    def surface_aovs(self, o, d, depth, opacity):
        """(albedo ``mi.Color3f``, normal ``mi.Vector3f``) of camera rays (world, from their
        centres) at their expected surface point (``depth`` / ``opacity``), times their opacity
        (as a film's premultiplied colour); the learned albedo (``materials``) or the baked one."""
        t = depth / dr.maximum(opacity, 1e-6)
        x_f, d_f, _ = (self.placement or _IDENTITY).rays(mi.Point3f(o + d * t), d)
        with dr.suspend_grad():
            albedo = self.surface(mi.Point3f(x_f), d_f)[0]
            normal = probe_normals(self, o, d, t)
        shows = opacity > 0.0
        return dr.select(shows, albedo * opacity, 0.0), dr.select(shows, normal * opacity, 0.0)

    def gradient_normals(self, x, d):
        """At world points ``x`` seen along world unit directions ``d``: the unit world normal
        -grad sigma (``_normal``), facing -d (``normals.probe``'s fallback)."""
        x_f, _, _ = (self.placement or _IDENTITY).rays(x, d)
        return self._normal(mi.Point3f(x_f), d)

    def field_points(self, x):
        """World points ``x`` in the field's frame."""
        return mi.Point3f((self.placement or _IDENTITY).rays(x, mi.Vector3f(0.0, 0.0, 1.0))[0])

    def _normal(self, x, d):
        """The unit world normal -grad sigma at field points ``x`` facing the world rays of unit
        direction ``d``, or -d where sigma is flat (see ``scatter``)."""
        h = self.step
        with dr.suspend_grad():
            grad = [self.field.density(x + h * e) - self.field.density(x - h * e)
                    for e in (mi.Vector3f(1, 0, 0), mi.Vector3f(0, 1, 0), mi.Vector3f(0, 0, 1))]
            n_field = -mi.Vector3f(*grad)
            flat = dr.squared_norm(n_field) <= 1e-12
            n = self.placement.normals(n_field) if self.placement is not None else dr.normalize(n_field)
            n = dr.select(flat, -d, n)
            return dr.select(dr.dot(n, d) > 0, -n, n)

    def field_rays(self, o, d, t_hit=None) -> dict:
        """Rays (from the camera centre, or a path vertex) in the field's frame: o, d (field
        units), near, far, steps, and per ray t_max (where the field ends: the box's exit, the
        first shape at scene distance ``t_hit``), start (field distance of o from the ray's
        origin) and scale (field units per scene unit).

        Every ray samples the field wherever it crosses the box [-bound, bound]^3, whatever
        its distance: near and far are the training cameras' range, not a clip. The bins keep
        the trained step dt and phase, the centre of bin k at near + (j + k + 1/2) dt for the
        least whole j that puts it past the box's entry (or the origin, for a ray that starts
        inside the box), so that along a training camera's ray the samples are the ones it was
        trained at, and every sample lies on the ray's chord of the box. A contracted field seen
        ``whole`` marches from near to infinity instead. With a ``crop`` box the chord is the
        one of the field's box and the crop box together."""
        rays = dict(o=o, d=d, near=self.near, far=self.far, steps=self.samples)
        crop = None if self.crop is None else _box_interval(o, d, *self.crop)   # scene distances
        o, d, scale = (self.placement or _IDENTITY).rays(o, d)
        zero = dr.zeros(mi.Float, dr.width(o))
        rays.update(o=o, d=d, start=zero, scale=mi.Float(scale) + zero)
        if not self.whole or crop is not None:
            bound = self.grid.bound if self.grid is not None else self.field.bound
            dt = self.step
            t_in, t_out = march.box_interval(o, d, bound)
            if crop is not None:
                t_in, t_out = dr.maximum(t_in, crop[0] * scale), dr.minimum(t_out, crop[1] * scale)
            hits = (t_in <= t_out) & (t_out > 0.0)
            # The first bin whose centre lies past the entry (or the origin): all samples are
            # on the chord; start (the bin's edge) may lie up to dt / 2 before it.
            k = dr.ceil((dr.maximum(t_in, 0.0) - self.near) / dt - 0.5)
            start = dr.select(hits, self.near + k * dt, 0.0)
            rays.update(o=mi.Point3f(o + d * start), near=0.0, far=(box_steps(bound, dt) + 1) * dt,
                        steps=box_steps(bound, dt) + 1, start=start, t_max=dr.select(hits, t_out - start, -1.0))
        if t_hit is not None:
            t_hit = t_hit * scale - rays["start"]
            rays["t_max"] = dr.minimum(rays["t_max"], t_hit) if "t_max" in rays else t_hit
        dr.eval({k: v for k, v in rays.items() if not isinstance(v, (int, float))})
        return rays


_IDENTITY = Placement()


def _box_interval(o, d, lo, hi) -> tuple:
    """(t_enter, t_exit) of rays with the box [lo, hi] ((3,) each)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    centre, half = mi.Vector3f(*(0.5 * (lo + hi)).tolist()), mi.Vector3f(*(0.5 * (hi - lo)).tolist())
    return march.box_interval(mi.Point3f(o) - centre, d, half)
