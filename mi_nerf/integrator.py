"""The ``nerf`` integrator: a radiance field rendered by Mitsuba and differentiated by Dr.Jit.

For each camera ray r(t) = o + t d the integrator returns the volume rendering estimate

    C(r) = sum_i T_i alpha_i c(x_i, d) + T_S c_bg,   t_i stratified in [near, far]

(see ``compositing``), composited in sRGB like the training images and converted to
linear radiance, as Mitsuba films expect. The film's alpha is the opacity 1 - T_S; the
AOVs ``depth`` (expected t) and ``opacity`` are available with ``aovs="depth,opacity"``.

Plugin parameters (XML or ``mi.load_dict``):

    checkpoint   string   a trained field (``.npz``); without it a freshly initialised one
    field        string   field type, ``classic`` or ``hash`` (default: the checkpoint's,
                          else classic)
    encoding     string   ``frequency`` (default) or ``none``; fresh fields only
    samples      integer  stratified samples per ray over [near, far]: with an occupancy
                          grid, the step count of the march (dt = (far - near) / samples),
                          of which only those in occupied cells exist
    near, far    float    sampling range along the ray (far > near >= 0), field units
    background   rgb      colour behind the field, or the string ``environment``:
                          the scene's environment emitter, seen through the field
    jitter       boolean  jitter pixel positions and samples with the render seed, as in
                          training (false: pixel centres and bin centres, deterministic)
    seed         integer  initialisation seed of a fresh field (0)
    chunk        integer  bins per pass (rays x samples), to bound memory (2^18 for classic;
                          for hash 2^26, and 2^24 in passes with gradients: its march
                          keeps only the samples in occupied cells, ~26 of 256 bins on
                          lego, and rendering holds only a few per ray at a time; larger
                          passes launch fewer kernels)
    aovs         string   comma-separated extra channels: ``depth``, ``opacity``
    occupancy    boolean  march through the checkpoint's occupancy grid, where it has
                          one (true): no sample in empty cells, early termination
    to_world     transform  places the coordinates of the field's training data in the
                          scene (``placement``; default identity): a field trained on a
                          scene's dataset renders back into that scene's XML without one.
                          The field's own box maps to the data's by the checkpoint's
                          ``frame`` (``frame.Frame``). With a transform or a frame, each
                          ray samples the field wherever it crosses the box, at the
                          trained step (far - near) / samples in the field's units; near
                          and far no longer bound the range.
    surfaces     integrator a nested sampling integrator (e.g. ``path``) that renders the
                          scene's shapes and emitters. Each ray then integrates the field
                          only up to the first shape it hits, and the nested integrator's
                          radiance for that ray (the shape, or the environment) takes the
                          place of ``background``: exact depth order per ray. A scene with
                          shapes and no ``surfaces`` gets Mitsuba's default ``path``; a
                          scene without shapes renders the field alone, as before.

Composition with the scene happens in the field's own space, sRGB, as in training: the
nested radiance L enters as the background linear_to_srgb(L), so a transparent field
passes it unchanged (HDR included) and the field alone over white renders as before.
The nested radiance is a constant for gradients; the film's alpha is 1 with ``surfaces``
(as Mitsuba's own integrators), else the field's opacity.

``samples``, ``near``, ``far`` and ``background`` default to the values the checkpoint was
trained with (its ``render`` record), else to 192, 2, 6 and white: an XML naming only the
checkpoint renders what ``mi-nerf eval`` scores.

``mi.traverse(integrator)`` exposes the field's parameters (``layer0.weight``, ...) as
differentiable tensors. Gradients (``mi.render`` followed by ``dr.backward``) recompute
the field chunk by chunk, so memory stays bounded for any image size.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from . import checkpoint as ckpt
from . import march, volume
from .placement import Placement, box_steps
from .field import FIELDS, make_field
from .frame import Frame
from .errors import InputError

_KNOWN = {"checkpoint", "field", "encoding", "samples", "near", "far", "background", "jitter",
          "seed", "chunk", "aovs", "occupancy", "to_world", "surfaces"}
_AOVS = ("depth", "opacity")


def srgb_to_linear(c):
    # Not clipped at 1: an HDR environment seen through the field (converted to sRGB and
    # back) keeps its radiance; the field's own colours are sigmoids, within [0, 1].
    c = dr.maximum(c, 0.0)
    return dr.select(c <= 0.04045, c * (1.0 / 12.92), dr.power((c + 0.055) * (1.0 / 1.055), 2.4))


def linear_to_srgb(c):
    c = dr.maximum(c, 0.0)
    return dr.select(c <= 0.0031308, c * 12.92, 1.055 * dr.power(c, 1.0 / 2.4) - 0.055)


class NerfIntegrator(mi.ad.integrators.common.ADIntegrator):
    def __init__(self, props: mi.Properties):
        unknown = sorted(set(props.keys()) - _KNOWN)
        if unknown:
            raise InputError(f"nerf integrator: unknown parameter(s) {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(_KNOWN))}")
        super().__init__(mi.Properties())
        self.field, grid, trained, self.frame = self._make_field(props)
        # Where the XML is silent, render as the checkpoint was trained (its "render" record).
        self.samples = int(props.get("samples", trained.get("samples", 192)))
        self.near = float(props.get("near", trained.get("near", 2.0)))
        self.far = float(props.get("far", trained.get("far", 6.0)))
        if self.samples < 1:
            raise InputError(f"nerf integrator: samples must be at least 1 (got {self.samples})")
        if not (self.near >= 0.0 and self.far > self.near):
            raise InputError(f"nerf integrator: need 0 <= near < far (got near={self.near}, far={self.far})")
        self.jitter = bool(props.get("jitter", False))
        chunk = props.get("chunk", None)
        bg = props.get("background", None)
        if isinstance(bg, str):
            if bg != "environment":
                raise InputError(f"nerf integrator: background must be an rgb value or 'environment', not {bg!r}")
            self.background = "environment"
        else:
            self.background = mi.ScalarColor3f(bg if bg is not None else trained.get("background", 1.0))
        self.aovs = [a.strip() for a in str(props.get("aovs", "")).split(",") if a.strip()]
        bad = [a for a in self.aovs if a not in _AOVS]
        if bad:
            raise InputError(f"nerf integrator: unknown aovs {', '.join(bad)}; available: {', '.join(_AOVS)}")
        self.chunk = None if chunk is None else int(chunk)
        if self.chunk is not None and self.chunk < 1:
            raise InputError(f"nerf integrator: chunk must be at least 1 (got {self.chunk})")
        self.grid = grid if bool(props.get("occupancy", True)) else None
        # The scene's transform places the data's coordinates (those the field was trained
        # from: its checkpoint's frame).
        self.placement = (Placement(props.get("to_world", None), self.frame)
                          if "to_world" in props or not self.frame.is_identity else None)
        self.surfaces = props.get("surfaces", None)
        if self.surfaces is not None and not isinstance(self.surfaces, mi.SamplingIntegrator):
            raise InputError("nerf integrator: 'surfaces' must be a sampling integrator (e.g. path), "
                             f"not {type(self.surfaces).__name__}")
        self._default_surfaces = None  # Mitsuba's path tracer, for scenes with shapes but no 'surfaces'
        # Of the last render: samples placed, field evaluations, colour network evaluations
        # (per sample, or per ray for deferred shading).
        self.generated = self.evaluated = self.colored = 0

    @staticmethod
    def _make_field(props):
        kind = props.get("field", None)
        if kind is not None and kind not in FIELDS:
            raise InputError(f"nerf integrator: field must be one of {', '.join(FIELDS)}, not {kind!r}")
        path = props.get("checkpoint", "")
        if path:
            field, meta, grid = ckpt.load(path, kind=kind)
            enc = props.get("encoding", None)
            if enc is not None and field.config().get("encoding") != enc:
                raise InputError(f"nerf integrator: checkpoint {path} was trained with encoding "
                                 f"{field.config().get('encoding')!r}, not {enc!r}")
            return field, grid, meta.get("render") or {}, ckpt.frame_of(meta, path)
        config = {"seed": int(props.get("seed", 0))}
        if "encoding" in props:
            config["encoding"] = props.get("encoding")
        if "encoding" in config and kind == "hash":
            raise InputError("nerf integrator: 'encoding' applies to the classic field only")
        return make_field(kind or "classic", **config), None, {}, Frame.identity()

    # ------------------------------------------------------------------ Mitsuba interface
    def aov_names(self):
        return list(self.aovs)

    def traverse(self, callback):
        for name, value in self.field.params.items():
            callback.put(name, value, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys=[]):
        pass  # the field reads its parameter tensors directly

    def to_string(self):
        return (f"NerfIntegrator[field={self.field.kind}, samples={self.samples}, "
                f"near={self.near}, far={self.far}, params={self.field.n_params()}]")

    def render(self, scene, sensor=0, seed=0, spp=0, develop=True, evaluate=True):
        if not develop:
            raise InputError("nerf integrator: develop=False is not supported")
        sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
        with dr.suspend_grad():
            sampler, spp = self.prepare(sensor, seed, spp, self.aov_names())
            ray, weight, pos, clip = self.sample_rays(scene, sensor, sampler)
            behind = self.trace_surfaces(scene, sampler, ray, clip)
            radiance, depth, opacity = self.trace(scene, ray, seed, behind=behind, copies=self._copies(spp))
            return self._develop(sensor.film(), pos, ray, weight, radiance, depth, opacity, behind is not None)

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
        sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
        with dr.suspend_grad():
            sampler, spp = self.prepare(sensor, seed, spp, self.aov_names())
            ray, weight, pos, clip = self.sample_rays(scene, sensor, sampler)
            behind = self.trace_surfaces(scene, sampler, ray, clip)  # the same as in the forward pass
            n = dr.width(ray.o)
            # Adjoint of each ray's outputs: differentiate the (linear) film step alone,
            # then recompute the field chunk by chunk against it (bounded memory).
            with dr.resume_grad():
                # Opaque, not literal zeros: Dr.Jit folds min/max of literals, dropping AD.
                proxies = [dr.opaque(mi.Color3f, 0, n), dr.opaque(mi.Float, 0, n), dr.opaque(mi.Float, 0, n)]
                dr.enable_grad(proxies)
                image = self._develop(sensor.film(), pos, ray, weight, *proxies, behind is not None)
                dr.set_grad(image, grad_in)
                dr.enqueue(dr.ADMode.Backward, image)
                dr.traverse(dr.ADMode.Backward)
                adjoint = [dr.grad(p) for p in proxies]  # (dr.grad reads 0 while suspended)
            dr.eval(adjoint)
            self.trace(scene, ray, seed, adjoint=adjoint, behind=behind, copies=self._copies(spp))

    def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
        raise NotImplementedError("nerf integrator: forward-mode derivatives are not supported; "
                                  "use dr.backward")

    # ------------------------------------------------------------------ the work
    def _copies(self, spp: int) -> int:
        """Identical consecutive rays: a pixel's samples all go through its centre without jitter."""
        return 1 if self.jitter else int(spp)

    def sample_rays(self, scene, sensor, sampler):
        """One ray per pixel sample: jittered in the pixel (``jitter``) or at its centre.

        Returns (rays from the camera centre, weights, film positions, clip: the distance
        from the centre to where Mitsuba's ray starts, on the near-clip plane).
        """
        film = sensor.film()
        size = film.crop_size()
        spp = sampler.sample_count()
        idx = dr.arange(mi.UInt32, dr.prod(size) * spp) // spp
        pos = mi.Vector2u(idx % size[0], idx // size[0])
        offset = sampler.next_2d() if self.jitter else mi.Vector2f(0.5)
        pos_f = mi.Vector2f(pos) + offset
        scale = dr.rcp(mi.ScalarVector2f(size))
        ray, weight = sensor.sample_ray(time=0.0, sample1=0.0, sample2=pos_f * scale,
                                        sample3=mi.Vector2f(0.5))
        clip = mi.Float(0.0)
        if hasattr(sensor, "near_clip"):
            # Mitsuba starts camera rays on the near-clip plane; NeRF's t counts from the
            # camera centre, so step back to it (near_clip / cos of the angle to the axis).
            forward = dr.normalize(sensor.world_transform() @ mi.Vector3f(0, 0, 1))
            clip = sensor.near_clip() / dr.dot(ray.d, forward)
            ray.o -= ray.d * clip
        pos_splat = mi.Vector2f(pos) + mi.Vector2f(film.crop_offset())
        return ray, weight, pos_splat if film.rfilter().is_box_filter() else pos_splat + offset, clip

    def trace_surfaces(self, scene, sampler, ray, clip):
        """What lies behind the field along each ray, from the nested ``surfaces``
        integrator: (distance of the first shape from the camera centre, inf where none;
        its radiance as an sRGB background), or None without one."""
        surfaces = self.surfaces
        if surfaces is None:
            if not scene.shapes():
                return None
            if self._default_surfaces is None:  # shapes need something to render them
                self._default_surfaces = mi.load_dict({"type": "path"})
            surfaces = self._default_surfaces
        start = mi.Ray3f(ray.o + ray.d * clip, ray.d, ray.time, ray.wavelengths)
        hit = scene.ray_intersect(start)
        t_hit = dr.select(hit.is_valid(), hit.t + clip, dr.inf)
        radiance = surfaces.sample(scene, sampler, mi.RayDifferential3f(start), None, True)[0]
        background = linear_to_srgb(mi.Color3f(radiance))
        dr.eval(t_hit, background)
        return t_hit, background

    def _background(self, scene, direction):
        if isinstance(self.background, str):
            env = scene.environment()
            if env is None:
                raise InputError("nerf integrator: background='environment', but the scene has no environment emitter")
            si = dr.zeros(mi.SurfaceInteraction3f, dr.width(direction))
            si.wi = -direction
            return linear_to_srgb(mi.Color3f(env.eval(si)))
        return mi.Color3f(self.background)

    def _chunk(self, gradients: bool) -> int:
        """Bins per pass: the ``chunk`` parameter, or its default (the docstring)."""
        if self.chunk is not None:
            return self.chunk
        if self.field.kind != "hash":
            return 1 << 18
        return 1 << 24 if gradients else 1 << 26

    def trace(self, scene, ray, seed=0, adjoint=None, behind=None, copies: int = 1):
        """Render all rays in chunks of ``chunk`` samples: (linear radiance, depth, opacity).

        ``behind``: what ``trace_surfaces`` found (the field ends at the first shape, whose
        radiance is the background), or None. ``copies``: the rays come in runs of that many
        identical ones (the samples of a pixel without jitter): the field is traced once per
        run, and only the background (a nested path tracer's noisy radiance) differs within
        one. With ``adjoint`` (gradients of the three outputs per ray), backpropagates each
        chunk into the field parameters instead and returns None.
        """
        n = dr.width(ray.o)
        first = dr.arange(mi.UInt32, n // copies) * copies
        o, d = dr.gather(mi.Point3f, ray.o, first), dr.gather(mi.Vector3f, ray.d, first)
        rays = self._field_rays(o, d, None if behind is None else dr.gather(mi.Float, behind[0], first))
        steps = rays.pop("steps")
        per_chunk = max(1, self._chunk(adjoint is not None) // steps)
        seed = dr.opaque(mi.UInt32, int(seed) & 0xFFFFFFFF)
        outs = None if adjoint else [dr.zeros(mi.Color3f, n), dr.zeros(mi.Float, n), dr.zeros(mi.Float, n)]
        self.generated = self.evaluated = self.colored = 0
        for start in range(0, n // copies, per_chunk):
            m = min(per_chunk, n // copies - start)
            idx = dr.arange(mi.UInt32, m) + dr.opaque(mi.UInt32, start)
            take = {k: (v if isinstance(v, (int, float)) else dr.gather(type(v), v, idx)) for k, v in rays.items()}
            # Behind a scene, the background differs per copy: composite over black here
            # and add T * background per copy below (the same sum as compositing does).
            background = self._background(scene, dr.gather(mi.Vector3f, d, idx)) if behind is None else 0.0
            with dr.resume_grad(when=adjoint is not None):
                out = volume.render_rays(self.field, take["o"], take["d"], take["near"], take["far"], steps,
                                         mi.Color3f(background), seed if self.jitter else None,
                                         dr.opaque(mi.UInt32, start * steps), grid=self.grid,
                                         t_max=take.get("t_max"))
                self.evaluated += out.evaluated
                self.generated += out.generated
                self.colored += out.colored
                rgb, depth, opacity = out.rgb, out.depth, out.opacity
                if self.placement is not None:  # back to scene units, from the camera centre
                    depth = (take["start"] * opacity + depth) / take["scale"]
                each = dr.arange(mi.UInt32, m * copies) + dr.opaque(mi.UInt32, start * copies)
                if copies > 1:
                    run = dr.arange(mi.UInt32, m * copies) // copies
                    rgb, depth, opacity = (dr.gather(type(v), v, run) for v in (rgb, depth, opacity))
                if behind is not None:
                    rgb = rgb + (1.0 - opacity) * dr.gather(mi.Color3f, behind[1], each)
                values = (srgb_to_linear(rgb), depth, opacity)
                if adjoint is not None:
                    dr.eval(values)  # forward first, not recomputed inside the backward kernels
                    da = [dr.gather(type(a), a, each) for a in adjoint]
                    dr.backward_from(dr.sum(dr.dot(values[0], da[0]) + values[1] * da[1]
                                            + values[2] * da[2]))
                    continue
            for buf, value in zip(outs, values):
                dr.scatter(buf, value, each)
            dr.eval(outs)
        return outs

    def _field_rays(self, o, d, t_hit=None) -> dict:
        """Camera rays (from the camera centre) in the field's frame: o, d (field units),
        near, far, steps, and per ray t_max (where the field ends: the box's exit, the first
        shape at scene distance ``t_hit``), start (field distance of o from the camera
        centre) and scale (field units per scene unit)."""
        rays = dict(o=o, d=d, near=self.near, far=self.far, steps=self.samples)
        scale = 1.0
        if self.placement is not None:
            o, d, scale = self.placement.rays(o, d)
            # Sample the box's chord at the trained step: start each ray where it enters.
            bound = self.grid.bound if self.grid is not None else self.field.bound
            dt = (self.far - self.near) / self.samples
            t_in, t_out = march.box_interval(o, d, bound)
            hits = t_in <= t_out
            start = dr.select(hits, dr.maximum(t_in, 0.0), 0.0)
            steps = box_steps(bound, dt)
            rays.update(o=mi.Point3f(o + d * start), d=d, near=0.0, far=steps * dt, steps=steps, start=start,
                        scale=mi.Float(scale) + dr.zeros(mi.Float, dr.width(o)),
                        t_max=dr.select(hits, t_out - start, -1.0))
        if t_hit is not None:
            t_hit = t_hit * scale - rays.get("start", 0.0)
            rays["t_max"] = dr.minimum(rays["t_max"], t_hit) if "t_max" in rays else t_hit
        dr.eval({k: v for k, v in rays.items() if not isinstance(v, (int, float))})
        return rays

    def _develop(self, film, pos, ray, weight, radiance, depth, opacity, opaque=False):
        """The film's image of the rays' radiance (weighted), alpha (the opacity, or 1 with
        ``surfaces``) and AOVs, splatted at ``pos``."""
        block = film.create_block()
        aovs = {"depth": depth, "opacity": opacity}
        rgb = radiance * weight
        # The channels of an RGB film's block, in Mitsuba's order: R, G, B, [A,] W, the AOVs
        # (Mitsuba's ADIntegrator writes them so, in a private helper). The variants are RGB
        # (backend.SUPPORTED_VARIANTS); films that lay out their own channels are refused.
        if mi.has_flag(film.flags(), mi.FilmFlags.Special):
            raise InputError(f"the nerf integrator renders into RGB films such as hdrfilm, not {film}")
        alpha = [1.0 if opaque else opacity] if mi.has_flag(film.flags(), mi.FilmFlags.Alpha) else []
        values = [rgb.x, rgb.y, rgb.z, *alpha, 1.0, *[aovs[a] for a in self.aovs]]
        block.put(pos, [v + dr.zeros(mi.Float, dr.width(pos)) for v in values])
        film.put_block(block)
        return film.develop()
