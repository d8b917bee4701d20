"""The ``nerf`` integrator: a radiance field rendered by Mitsuba and differentiated by Dr.Jit.

For each camera ray r(t) = o + t d the integrator returns the volume rendering estimate

    C(r) = sum_i T_i alpha_i c(x_i, d) + T_S c_bg,   t_i stratified in [near, far]

(see ``render.compositing``), composited in sRGB like the training images and converted
to linear radiance, as Mitsuba films expect. The film's alpha is the opacity 1 - T_S (1
with ``surfaces``, as Mitsuba's own integrators); the AOVs ``depth`` (expected t) and
``opacity`` are available with ``aovs="depth,opacity"``. This class is the Mitsuba glue
(parameters, the render calls); the work is ``render.tracing``'s.

.. list-table:: Parameters (XML or ``mi.load_dict``)

   * - checkpoint (string)
     - a trained field (``.npz``); without it a freshly initialised one
   * - field (string)
     - ``classic`` or ``hash`` (default: the checkpoint's, else classic)
   * - encoding (string)
     - ``frequency`` (default) or ``none``; fresh classic fields only
   * - samples (integer)
     - stratified samples per ray over [near, far]: with an occupancy grid, the step count
       of the march (dt = (far - near) / samples), of which only those in occupied cells
       exist (default: the checkpoint's, else 192)
   * - near, far (float)
     - the training cameras' range along their rays, far > near >= 0, field units (default:
       the checkpoint's, else 2 and 6): with ``samples`` they set the step dt = (far - near) /
       samples and the bins' phase, not a clip. Every ray samples the field wherever it
       crosses the field's box [-bound, bound]^3, from any camera (a contracted field seen
       from its own frame: from near to infinity)
   * - background (rgb or string)
     - the colour behind the field, or ``environment``: the scene's environment emitter,
       seen through the field (default: the checkpoint's, else white)
   * - jitter (boolean)
     - jitter pixel positions and samples with the render seed, as in training (false:
       pixel centres and bin centres, deterministic)
   * - seed (integer)
     - initialisation seed of a fresh field (0)
   * - chunk (integer)
     - bins per pass (rays x samples), to bound memory (``FieldRenderer.chunk_size``)
   * - aovs (string)
     - comma-separated extra channels: ``depth``, ``opacity``, ``albedo`` (the learned diffuse
       albedo at each ray's expected surface point, times its opacity: channels albedo.R/G/B;
       needs a checkpoint trained with ``--materials``), ``normals`` (the shading normal there,
       world space, facing the camera, times the opacity: normals.X/Y/Z); in both transports
   * - occupancy (boolean)
     - march through the checkpoint's occupancy grid, where it has one (true): no sample
       in empty cells, early termination
   * - crop (string)
     - "x0 y0 z0 x1 y1 z1": a box in the scene's coordinates outside which the field is
       empty, for every ray (camera, bounce and shadow rays): a capture's object without its
       room (default: none)
   * - to_world (transform)
     - places the coordinates of the field's training data in the scene
       (``render.placement``; default identity): a field trained on a scene's dataset
       renders back into that scene's XML without one. The field's own box maps to the
       data's by the checkpoint's ``frame``. Rays sample the box at the trained step in the
       field's units, wherever they cross it (``near, far``).
   * - transport (string)
     - ``camera`` (default): the field is seen along camera rays only, in front of what the
       nested ``surfaces`` integrator renders behind it; ``path``: the field in the scene's
       light transport (``render.transport``): every path segment, from the camera or a
       bounce, passes through it, and every shadow ray is attenuated by it, so it casts
       shadows and is seen in mirrors and through glass. ``surfaces`` is not used then.
   * - max_depth (integer)
     - with ``transport="path"``: the longest path in vertices, as Mitsuba's integrators
       count (8; 1: emitters and the field seen directly)
   * - appearance (string)
     - with ``transport="path"`` (the camera transport refuses ``lit``): ``emissive``
       (default: the field emits what was photographed, view-dependent, and absorbs; the
       scene's light does not change it) or ``lit`` (the field as a scattering medium:
       extinction from its density, the ``phase`` function; it emits nothing and is lit by
       the scene's emitters, so it darkens in another object's shadow and takes a coloured
       light's tint; a scene without emitters is refused). Its albedo is the checkpoint's
       learned materials (``mi-nerf train --materials``: a diffuse albedo and a clear coat,
       ``render.lobes``) where it has them; otherwise (said once, in one line) its colour
       seen along the incoming ray, read as an albedo: the capture's shading is then lit a
       second time (baked light)
   * - phase (string)
     - with ``appearance="lit"`` (the camera transport refuses ``isotropic``): ``diffuse`` (default: the field's
       surface reflects as a surface where the path scatters, Lambertian in its albedo plus
       the learned coat, about the shading normal of ``render.normals.probe``; so a dense
       field reflects as its exported mesh does) or ``isotropic`` (Mitsuba's homogeneous
       media, in the albedo alone; a dense isotropic medium reflects several times less than
       a diffuse surface of the same albedo)
   * - surfaces (integrator)
     - a nested sampling integrator (e.g. ``path``) that renders the scene's shapes and
       emitters. Each ray then integrates the field only up to the first shape it hits,
       and the nested integrator's radiance for that ray (the shape, or the environment)
       takes the place of ``background``: exact depth order per ray. A scene with shapes
       and no ``surfaces`` gets Mitsuba's default ``path``; a scene without shapes renders
       the field alone.

Composition with the scene happens in the field's own space, sRGB, as in training: the
nested radiance L enters as the background linear_to_srgb(L), so a transparent field
passes it unchanged (HDR included) and the field alone over white renders as before. The
nested radiance is a constant for gradients.

``mi.traverse(integrator)`` exposes the field's parameters (``layer0.weight``, ...) as
differentiable tensors. Gradients (``mi.render`` followed by ``dr.backward``) recompute
the field chunk by chunk, so memory stays bounded for any image size.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

from ..data.frame import Frame
from ..errors import InputError
from ..fields import FIELDS, make_field
from ..render import tracing, transport
from ..render.placement import Placement
from ..train import checkpoint as ckpt

_KNOWN = {"checkpoint", "field", "encoding", "samples", "near", "far", "background", "jitter",
          "seed", "chunk", "aovs", "occupancy", "to_world", "surfaces", "transport", "max_depth", "appearance",
          "phase", "crop"}
TRANSPORTS = ("camera", "path")
APPEARANCES = ("emissive", "lit")


class NerfIntegrator(mi.ad.integrators.common.ADIntegrator):
    def __init__(self, props: mi.Properties):
        unknown = sorted(set(props.keys()) - _KNOWN)
        if unknown:
            raise InputError(f"nerf integrator: unknown parameter(s) {', '.join(unknown)}; "
                             f"known: {', '.join(sorted(_KNOWN))}")
        super().__init__(mi.Properties())
        field, grid, trained, self.frame, materials = _field(props)
        self.transport, self.max_depth, self.appearance, self.phase = _transport(props)
        # The scene's transform places the data's coordinates (those the field was trained
        # from: its checkpoint's frame); every ray samples the field's box where it crosses it.
        placement = Placement(props.get("to_world", None), self.frame)
        self.renderer = tracing.FieldRenderer(
            field, grid if bool(props.get("occupancy", True)) else None, *_range(props, trained),
            placement=placement, jitter=bool(props.get("jitter", False)), chunk=_chunk(props),
            background=_background(props, trained),
            # A contracted field is seen whole by the cameras of its own frame; placed in a
            # scene (to_world) or in its light transport, it is its inner box.
            whole=field.contract and "to_world" not in props and self.transport == "camera", crop=_crop(props))
        self.aovs = _aovs(props)
        self.renderer.materials = _check_materials(materials, props.get("checkpoint", ""), self.appearance,
                                                   self.aovs)
        self.surfaces = props.get("surfaces", None)
        if self.surfaces is not None and not isinstance(self.surfaces, mi.SamplingIntegrator):
            raise InputError("nerf integrator: 'surfaces' must be a sampling integrator (e.g. path), "
                             f"not {type(self.surfaces).__name__}")
        self._default_surfaces = None  # Mitsuba's path tracer, for scenes with shapes but no 'surfaces'

    # The renderer's settings, read and set as the integrator's own.
    field = property(lambda self: self.renderer.field, lambda self, v: setattr(self.renderer, "field", v))
    grid = property(lambda self: self.renderer.grid, lambda self, v: setattr(self.renderer, "grid", v))
    samples = property(lambda self: self.renderer.samples)
    near = property(lambda self: self.renderer.near)
    far = property(lambda self: self.renderer.far)
    jitter = property(lambda self: self.renderer.jitter)
    placement = property(lambda self: self.renderer.placement)
    background = property(lambda self: self.renderer.background)
    # Of the last render: samples placed, field evaluations, colour network evaluations.
    generated = property(lambda self: self.renderer.generated)
    evaluated = property(lambda self: self.renderer.evaluated)
    colored = property(lambda self: self.renderer.colored)

    # ------------------------------------------------------------------ Mitsuba interface
    def aov_names(self):
        return tracing.aov_channels(self.aovs)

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
        if self.transport == "path":
            return self._render_paths(scene, sensor, seed, spp)
        with dr.suspend_grad():
            ray, weight, pos, behind, spp = self._rays(scene, sensor, seed, spp)
            radiance, depth, opacity = self.renderer.trace(scene, ray, seed, behind=behind, copies=self._copies(spp))
            return tracing.develop(sensor.film(), pos, weight, radiance, depth, opacity, self.aovs, behind is not None,
                                   self._surface(ray.o, ray.d, depth, opacity))

    def render_backward(self, scene, params, grad_in, sensor=0, seed=0, spp=0):
        sensor = scene.sensors()[sensor] if isinstance(sensor, int) else sensor
        if self.transport == "path":
            self._render_paths(scene, sensor, seed, spp, grad_in)
            return
        with dr.suspend_grad():
            ray, weight, pos, behind, spp = self._rays(scene, sensor, seed, spp)  # as in the forward pass
            n = dr.width(ray.o)
            # Adjoint of each ray's outputs: differentiate the (linear) film step alone,
            # then recompute the field chunk by chunk against it (bounded memory).
            with dr.resume_grad():
                # Opaque, not literal zeros: Dr.Jit folds min/max of literals, dropping AD.
                proxies = [dr.opaque(mi.Color3f, 0, n), dr.opaque(mi.Float, 0, n), dr.opaque(mi.Float, 0, n)]
                dr.enable_grad(proxies)
                image = tracing.develop(sensor.film(), pos, weight, *proxies, self.aovs, behind is not None)
                dr.set_grad(image, grad_in)
                dr.enqueue(dr.ADMode.Backward, image)
                dr.traverse(dr.ADMode.Backward)
                adjoint = [dr.grad(p) for p in proxies]  # (dr.grad reads 0 while suspended)
            dr.eval(adjoint)
            self.renderer.trace(scene, ray, seed, adjoint=adjoint, behind=behind, copies=self._copies(spp))

    def render_forward(self, scene, params, sensor=0, seed=0, spp=0):
        raise NotImplementedError("nerf integrator: forward-mode derivatives are not supported; "
                                  "use dr.backward")

    # ------------------------------------------------------------------ helpers
    def _render_paths(self, scene, sensor, seed, spp, grad_in=None):
        """The film of ``transport="path"``; with ``grad_in``, the image's gradient
        backpropagated into the field instead (the paths recomputed with AD on)."""
        if self.appearance == "lit" and not scene.emitters():
            raise InputError("nerf integrator: appearance 'lit' needs a scene with emitters (this one has none)")
        with dr.suspend_grad():
            sampler, spp = self.prepare(sensor, seed, spp, self.aov_names())
            ray, weight, pos, clip = tracing.camera_rays(sensor, sampler, self.jitter)
            start = mi.Ray3f(ray.o + ray.d * clip, ray.d, ray.time, ray.wavelengths)
            with dr.resume_grad(when=grad_in is not None):
                radiance, depth, opacity = transport.render_paths(self.renderer, scene, sampler, start, seed,
                                                                  self.max_depth, appearance=self.appearance,
                                                                  phase=self.phase)
                image = tracing.develop(sensor.film(), pos, weight, radiance, depth, opacity, self.aovs, True,
                                        self._surface(start.o, start.d, depth, opacity))
                if grad_in is None:
                    return image
                dr.set_grad(image, grad_in)
                dr.enqueue(dr.ADMode.Backward, image)
                dr.traverse(dr.ADMode.Backward)

    def _surface(self, o, d, depth, opacity):
        """The albedo and normal AOVs of camera rays (``FieldRenderer.surface_aovs``), where
        they are asked for (else None)."""
        if not set(self.aovs) & set(tracing.VECTOR_AOVS):
            return None
        with dr.suspend_grad():
            return self.renderer.surface_aovs(o, d, dr.detach(depth), dr.detach(opacity))

    def _rays(self, scene, sensor, seed, spp):
        """(camera rays, weights, film positions, what lies behind the field or None, spp)."""
        sampler, spp = self.prepare(sensor, seed, spp, self.aov_names())
        ray, weight, pos, clip = tracing.camera_rays(sensor, sampler, self.jitter)
        surfaces = self.surfaces
        if surfaces is None and scene.shapes():
            if self._default_surfaces is None:  # shapes need something to render them
                self._default_surfaces = mi.load_dict({"type": "path"})
            surfaces = self._default_surfaces
        behind = None if surfaces is None else tracing.surfaces_behind(scene, surfaces, sampler, ray, clip)
        return ray, weight, pos, behind, spp

    def _copies(self, spp: int) -> int:
        """Identical consecutive rays: a pixel's samples all go through its centre without jitter."""
        return 1 if self.jitter else int(spp)


def _field(props):
    """(field, occupancy grid or None, the checkpoint's render settings, its frame, its learned
    materials or None), the checkpoint read once."""
    kind = props.get("field", None)
    if kind is not None and kind not in FIELDS:
        raise InputError(f"nerf integrator: field must be one of {', '.join(FIELDS)}, not {kind!r}")
    path = props.get("checkpoint", "")
    if path:
        meta, arrays = ckpt.read(path)
        field, meta, grid = ckpt.from_arrays(meta, arrays, path, kind=kind)
        enc = props.get("encoding", None)
        if enc is not None and field.config().get("encoding") != enc:
            raise InputError(f"nerf integrator: checkpoint {path} was trained with encoding "
                             f"{field.config().get('encoding')!r}, not {enc!r}")
        return field, grid, meta.get("render") or {}, ckpt.frame_of(meta, path), ckpt.materials_of(meta, arrays, path)
    config = {"seed": int(props.get("seed", 0))}
    if "encoding" in props:
        config["encoding"] = props.get("encoding")
    if "encoding" in config and kind == "hash":
        raise InputError("nerf integrator: 'encoding' applies to the classic field only")
    return make_field(kind or "classic", **config), None, {}, Frame.identity(), None


_BAKED_SAID = []  # checkpoints already told about (once per process)


def _check_materials(material, path: str, appearance: str, aovs: list):
    """The checkpoint ``path``'s learned materials (``train.materials``), or None: refused
    where the ``albedo`` AOV needs them; a lit field without them is baked, said once per
    checkpoint."""
    if material is None and "albedo" in aovs:
        raise InputError(f"nerf integrator: aovs 'albedo' needs learned materials, and checkpoint "
                         f"{path or '(none)'} has none (train with --materials)")
    if material is None and appearance == "lit" and path not in _BAKED_SAID:
        _BAKED_SAID.append(path)
        mi.Log(mi.LogLevel.Warn, f"nerf integrator: checkpoint {path or '(none)'} has no learned materials: "
                                 "appearance 'lit' reads its photographed colour as the albedo (baked light)")
    return material


def _range(props, trained: dict) -> tuple:
    """(samples, near, far): the XML's, else as the checkpoint was trained (its "render" record)."""
    samples = int(props.get("samples", trained.get("samples", 192)))
    near = float(props.get("near", trained.get("near", 2.0)))
    far = float(props.get("far", trained.get("far", 6.0)))
    if samples < 1:
        raise InputError(f"nerf integrator: samples must be at least 1 (got {samples})")
    if not (near >= 0.0 and far > near):
        raise InputError(f"nerf integrator: need 0 <= near < far (got near={near}, far={far})")
    return samples, near, far


def _transport(props) -> tuple:
    """(transport, max_depth, appearance, phase), checked."""
    kind = props.get("transport", "camera")
    if kind not in TRANSPORTS:
        raise InputError(f"nerf integrator: transport must be one of {', '.join(TRANSPORTS)}, not {kind!r}")
    depth = int(props.get("max_depth", 8))
    if depth < 1:
        raise InputError(f"nerf integrator: max_depth must be at least 1 (got {depth})")
    if kind == "camera":  # (what the camera transport does anyway, emissive and no phase, may be said)
        ignored = [f"{k}={props.get(k)!r}" for k, same in (("appearance", "emissive"), ("phase", "diffuse"))
                   if k in props and props.get(k) != same]
        if ignored:
            raise InputError(f"nerf integrator: {', '.join(ignored)} apply to transport 'path' only, "
                             "and this one is 'camera' (it renders the field emissive)")
    appearance = props.get("appearance", "emissive")
    if appearance not in APPEARANCES:
        raise InputError(f"nerf integrator: appearance must be one of {', '.join(APPEARANCES)}, not {appearance!r}")
    phase = props.get("phase", "diffuse")
    if phase not in transport.PHASES:
        raise InputError(f"nerf integrator: phase must be one of {', '.join(transport.PHASES)}, not {phase!r}")
    return kind, depth, appearance, phase


def _background(props, trained: dict):
    bg = props.get("background", None)
    if isinstance(bg, str):
        if bg != "environment":
            raise InputError(f"nerf integrator: background must be an rgb value or 'environment', not {bg!r}")
        return "environment"
    return mi.ScalarColor3f(bg if bg is not None else trained.get("background", 1.0))


def _crop(props) -> tuple | None:
    """The ``crop`` box ("x0 y0 z0 x1 y1 z1", the scene's coordinates) as (lo, hi), or None."""
    if "crop" not in props:
        return None
    try:
        v = [float(x) for x in str(props.get("crop")).replace(",", " ").split()]
    except ValueError:
        v = []
    if len(v) != 6 or not all(a < b for a, b in zip(v[:3], v[3:])):
        raise InputError(f"nerf integrator: crop must be 'x0 y0 z0 x1 y1 z1' with x0 < x1, y0 < y1, z0 < z1, "
                         f"not {props.get('crop')!r}")
    return tuple(v[:3]), tuple(v[3:])


def _chunk(props) -> int | None:
    chunk = props.get("chunk", None)
    if chunk is not None and int(chunk) < 1:
        raise InputError(f"nerf integrator: chunk must be at least 1 (got {int(chunk)})")
    return None if chunk is None else int(chunk)


def _aovs(props) -> list:
    aovs = [a.strip() for a in str(props.get("aovs", "")).split(",") if a.strip()]
    bad = [a for a in aovs if a not in tracing.AOVS]
    if bad:
        raise InputError(f"nerf integrator: unknown aovs {', '.join(bad)}; available: {', '.join(tracing.AOVS)}")
    return aovs
