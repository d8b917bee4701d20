"""Fitting what a trained field's surface is made of, under the light its photos were taken in
(``mi-nerf train DATA RUN --materials``).

The emissive field is trained first (``loop.train``, the budget's first 1 - ``SHARE``); its
geometry then stays fixed, and ``fit`` learns its materials (``fields.material.MaterialField``:
a diffuse albedo a and a clear coat's weight k) so that, under the dataset's recorded light
(``data.light``), Mitsuba's light transport reproduces the training images:

    C(r) = O(r) [a(x_r) ((1 - k) S + k T_o S_T) + k(x_r) R(x_r, d_r)] + (1 - O(r)) c_bg   (linear),

for a training ray r of direction d_r, opacity O, expected surface point x_r; S is the radiance
a white Lambertian surface there reflects (``render.irradiance.reflected``: direct light with
the field's own shadows, one bounce of indirect light read from the emissive field), S_T the
same under a clear coat (each direction's light times t, 1 - F over its mean: what the coat
lets in) and T_o = t(n . -d_r) what it lets out toward the camera (``render.lobes``' diffuse
lobe: a share k of the surface coated), R what a clear coat reflects toward the camera
(``render.irradiance.coat``: under a sky, its reflection; without it, that reflection is
painted into the albedo, bluish on every colour). None depends on the materials, so they are
computed once per surface point, and the fit is a regression of a(x), k(x) on the pixels'
colours (``fit_albedo``'s robust objective). The
shading normals are ``render.normals.probe``'s, as the ``nerf`` integrator's lit field uses.
What the photos show beyond these two lobes (a metal, a rough coat, subsurface light) the
model cannot.

Data that records no light (a capture, ``mi-nerf poses`` output, an older dataset) gets its
light learned with the albedo (``LearnedLight``): an environment map (``render.envlight``, 16x8
texels of RGB radiance, exp of a parameter: non-negative; ``ENV_POINTS`` points), saved beside the checkpoint as
``light.exr`` and ``light.xml`` (a Mitsuba scene that uses it). S and R are then linear in the
map (``envlight.samples``: each direction's texel and the field's transmittance along it, and
the emissive field's radiance as the indirect light), and the fit is bilinear in albedo and
light. Their product alone is seen, so their scale is a choice (the gauge): the map's mean
radiance over the sphere (luminance, by solid angle) is held at twice the mean linear
luminance of the fitted pixels (an albedo of about a half where a surface sees the whole sky);
compare an albedo or a relit image with a true one after a per-channel scale (TensoIR's
median scale), as the benchmarks do.

The points are ``POINTS`` pixels drawn at random from every training view where the field
is opaque and, where the data has alpha, the image too (both > ``MIN_OPACITY``: not the edges,
whose colour is part background), at their centres.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

from . import checkpoint
from .metrics import mse_to_psnr
from ..data import cameras, images, light as light_record
from ..errors import InputError
from ..fields.material import MaterialField
from ..progress import bar as progress_bar
from ..render.placement import Placement
from ..render import envlight, irradiance, lobes
from ..render.srgb import linear_to_srgb, luminance, srgb_to_linear
from ..render.tracing import FieldRenderer

# The share of a --minutes budget the materials take (the surface points' light, then the fit).
SHARE = 0.3
POINTS = 1 << 18
SAMPLES = 16  # directions per point and strategy (``irradiance.reflected``)
MIN_OPACITY = 0.95
BATCH = 1 << 14
LR = 1e-2
LR_END = 0.1       # the material's learning rate at the fit's end, a share of LR (decayed exponentially)
COAT = True
ROBUST = 0.01
COAT_PENALTY = 0.002
SMOOTH = 0.3
SMOOTH_EPS = 0.01   # the smoothness's Charbonnier scale (linear albedo)
SMOOTH_RADIUS = 0.02
ALBEDO_COARSER = 2  # the albedo's finest cells, in the geometry's (``albedo_resolution``)
ENV_LR = 0.05        # the learned light's log radiance
ENV_POINTS = 1 << 16  # surface points where the light is learned (each sees every texel)


class LearnedLight:
    """The environment map learned where the data records no light (the module's description):
    ``params[NAME]`` the log radiance (texels, 3); ``up`` the data's up (the map's rows are
    elevations about it); ``mean`` the gauge, the map's solid-angle mean luminance."""
    NAME = "env.log"

    def __init__(self, up, mean: float):
        self.up, self.mean = np.asarray(up, np.float64), float(mean)
        texels = envlight.WIDTH * envlight.HEIGHT
        self.params = {self.NAME: mi.TensorXf(np.zeros((texels, 3), np.float32))}
        self.weight = mi.Float((envlight.solid_angles() / (4.0 * np.pi)).astype(np.float32))

    def log(self) -> mi.Color3f:
        t = self.params[self.NAME].array
        return mi.Color3f(*(dr.gather(mi.Float, t, dr.arange(mi.UInt32, dr.width(t) // 3) * 3 + c) for c in range(3)))

    def radiance(self) -> mi.Color3f:
        """The map (one value per texel), at the gauge's mean."""
        e = dr.exp(self.log())
        return e * (self.mean / dr.sum(self.weight * luminance(e)))

    def start_from(self, targets: dict, albedo: float = 0.5, ridge: float = 1e-3) -> None:
        """Start from the map that best explains the targets' pixels with one grey albedo (a
        linear least-squares fit of the light alone, ridge-regularised, clipped positive):
        left at zero, the albedo, which learns faster, takes the shading first."""
        env = targets["env"]
        o = np.array(targets["opacity"])[:, None]
        color = np.array(srgb_to_linear(targets["color"])).T
        background = np.array(targets["background"]).reshape(1, 3)
        want = (color - (1.0 - o) * background) / (np.maximum(o, 1e-3) * albedo) - np.array(env["field_s"]).T
        t = np.array(env["vis_s"]).reshape(len(o), env["texels"]).astype(np.float64)
        gram = t.T @ t
        e = np.linalg.solve(gram + ridge * np.trace(gram) / len(gram) * np.eye(len(gram)), t.T @ want)
        e = np.maximum(e, 1e-3 * max(float(e.mean()), 1e-6))
        self.params[self.NAME] = mi.TensorXf(np.log(e).astype(np.float32))

    def write(self, folder) -> Path:
        """``folder``/light.exr (the map) and light.xml (a scene with it as an envmap)."""
        folder = Path(folder)
        values = np.array(self.radiance()).T.reshape(envlight.HEIGHT, envlight.WIDTH, 3)
        images.write_exr(folder / "light.exr", values.astype(np.float32))
        images.atomic_write_text(folder / "light.xml", envlight.scene_xml("light.exr", self.up))
        return folder / "light.xml"


def renderer_of(path) -> FieldRenderer:
    """A ``FieldRenderer`` of checkpoint ``path`` in the data's coordinates (its frame placed
    by the identity), as it was trained to render."""
    field, meta, grid = checkpoint.load(path)
    r = meta.get("render") or {}
    return FieldRenderer(field, grid, int(r.get("samples", 192)), float(r.get("near", 2.0)), float(r.get("far", 6.0)),
                         placement=Placement(None, checkpoint.frame_of(meta, path)),
                         background=tuple(r.get("background", (1.0, 1.0, 1.0))))


def light_of(data_dir):
    """The Mitsuba scene of the dataset's recorded light, None where it records none (the
    light is then learned), or an error naming a file Mitsuba cannot load."""
    path = light_record.path_of(data_dir)
    if path is None:
        return None
    try:
        return mi.load_file(str(path))
    except Exception as e:  # noqa: BLE001  (Mitsuba raises RuntimeError with its own message)
        raise InputError(f"Mitsuba cannot load {path}: {e}") from None


def surface_targets(renderer, light, split, points: int | None = None, samples: int | None = None,
                    seed: int = 0) -> dict:
    """The fit's data: per surface point (up to ``points``, None: ``POINTS``; ``samples``
    directions per strategy, None: ``SAMPLES``) its field-frame position ``x``,
    opacity, the pixel's sRGB colour, the coat's T_o (``through``), and its shading S, S_T
    (``transmitted``) and coat R (linear) under ``light``; with ``light`` None, ``env``: their
    light-free samples (``envlight.samples``) instead."""
    points = POINTS if points is None else points   # (read when called: the module's settings)
    samples = SAMPLES if samples is None else samples
    rng = np.random.default_rng(seed)
    n_views, h, w = split.images.shape[:3]
    pick = rng.choice(n_views * h * w, size=min(4 * points, n_views * h * w), replace=False)
    view, pixel = pick // (h * w), pick % (h * w)
    o, d = cameras.rays(cameras.flatten_poses(split.poses), cameras.flatten_intrinsics(split.intrinsics),
                        mi.UInt32(view.astype(np.uint32)),
                        mi.Point2f((pixel % w + 0.5).astype(np.float32), (pixel // w + 0.5).astype(np.float32)),
                        split.distorted)
    x, normal, opacity = irradiance.surfaces(renderer, o, d)
    covered = split.alpha[view, pixel // w, pixel % w] > MIN_OPACITY  # (a capture's alpha is 1 everywhere)
    keep = np.flatnonzero((np.asarray(opacity) > MIN_OPACITY) & covered)[:points]
    idx = mi.UInt32(keep.astype(np.uint32))
    x, normal = dr.gather(mi.Point3f, x, idx), dr.gather(mi.Vector3f, normal, idx)
    view_d = dr.gather(mi.Vector3f, d, idx)
    color = split.images[view[keep], pixel[keep] // w, pixel[keep] % w]
    out = dict(x=renderer.field_points(x), opacity=dr.gather(mi.Float, opacity, idx),
               color=mi.Color3f(color.T.astype(np.float32)), background=srgb_to_linear(mi.Color3f(split.background)),
               through=lobes.through(dr.dot(normal, view_d)))
    if light is None:   # the light is learned: its samples, not its shading
        out["env"] = envlight.samples(renderer, x, normal, view_d, seed, split.frame.up)
    else:
        out["shading"], out["transmitted"] = irradiance.reflected(renderer, light, x, normal, samples, seed,
                                                                  through_coat=True)
        out["coat"] = irradiance.coat(renderer, light, x, normal, view_d, seed=seed)
    return out


def fit_albedo(material: MaterialField, targets: dict, seconds: float, seed: int = 0, progress: bool = True,
               steps: int | None = None, light: LearnedLight | None = None) -> dict:
    """Adam on ``material``'s parameters for ``seconds`` (or ``steps`` steps): batches of ``BATCH`` of
    the targets' points (all of them, in order, where they are fewer: drawing more than there are,
    with replacement, would only add noise at a higher cost), the material's learning rate decayed
    exponentially to ``LR_END`` of its start over the fit (by the clock, or by steps; a learned
    light's stays: decayed, it got less far in the budget; a constant rate leaves Adam's steps on
    the smoothness's gradients, of one size however small the differences, as noise that biased a
    uniform ball's albedo a few % low). The objective is robust, Charbonnier's sqrt(|e|^2 +
    ``ROBUST``^2) of the sRGB error e (a point whose light was misjudged, by a shadow the field
    casts wrongly, is an outlier; squares would paint it into the albedo), plus ``SMOOTH`` times
    sqrt(|a(x) - a(x + u)|^2 + ``SMOOTH_EPS``^2), u ~ N(0, ``SMOOTH_RADIUS``^2) per axis (an albedo
    smoothness, as TensoIR's and nvdiffrec's: surfaces are mostly of one paint; robust, a total
    variation, as nvdiffrec's L1, so that it flattens the shading's errors painted in as mottling
    and keeps the edges between paints, which squares would blur), plus ``COAT_PENALTY`` times the
    coat's mean weight (under an even sky a coat's reflection is nearly a constant, which the albedo
    explains as well: the coat only where the data needs it); with a ``light`` to learn (targets of
    ``env`` samples), its map too (no smoothness term: its texels are few, and one kept the sun from
    concentrating, leaving its shading in the albedo). Returns the last batch's mean squared error
    and the steps taken."""
    opt = mi.ad.Adam(lr=LR, beta_1=0.9, beta_2=0.99, epsilon=1e-15)
    learned = {} if light is None else light.params
    for name, value in {**material.params, **learned}.items():
        opt[name] = value
    if learned:
        opt.set_learning_rate({name: ENV_LR for name in learned})
    n = dr.width(targets["opacity"])
    rng = np.random.default_rng(seed + 1)
    deadline, done, loss_value = time.perf_counter() + seconds, 0, math.nan
    bar = progress_bar(total=None, desc="fitting the albedo", unit="it", disable=not progress)
    batch = min(n, BATCH)
    while (steps is None and time.perf_counter() < deadline) or (steps is not None and done < steps):
        idx = dr.arange(mi.UInt32, n) if n <= BATCH else mi.UInt32(rng.integers(0, n, BATCH).astype(np.uint32))
        take = {k: dr.gather(type(v), v, idx) for k, v in targets.items() if k not in ("background", "env")}
        take.update(idx=idx, env=targets.get("env"))
        spent = done / steps if steps is not None else 1.0 - (deadline - time.perf_counter()) / max(seconds, 1e-9)
        decay = LR_END ** min(max(spent, 0.0), 1.0)
        opt.set_learning_rate({k: LR * decay for k in material.params})
        material.set_params({k: opt[k] for k in material.params})
        learned.update({k: opt[k] for k in learned})
        jitter = mi.Vector3f(*[mi.Float(rng.normal(0, SMOOTH_RADIUS, batch).astype(np.float32)) for _ in range(3)])
        objective, loss = objective_of(material, take, targets["background"], jitter, light)
        dr.backward(objective)
        opt.step()
        loss_value, done = float(loss[0]), done + 1
        bar.update(1)
        bar.set_postfix(psnr=f"{mse_to_psnr(loss_value):.2f}", refresh=False)
    bar.close()
    material.set_params({k: opt[k] for k in material.params})
    learned.update({k: dr.detach(opt[k]) for k in learned})
    return {"steps": done, "loss": loss_value}


def objective_of(material: MaterialField, take: dict, background, jitter, light=None) -> tuple:
    """(the fit's objective, the mean squared sRGB error) on the points ``take`` (a batch of
    ``surface_targets``), ``jitter`` the smoothness term's offsets (see ``fit_albedo``); with a
    ``light`` to learn, S and R from its map and ``take``'s ``env`` samples of points ``idx``."""
    if light is not None:
        take = dict(take)
        take["shading"], take["transmitted"], take["coat"] = envlight.shade(light.radiance(), take["env"], take["idx"])
    a, k = material.evaluate(take["x"])
    if COAT:
        surface = a * ((1.0 - k) * take["shading"] + k * take["through"] * take["transmitted"]) + k * take["coat"]
    else:
        surface = a * take["shading"]
    pred = take["opacity"] * surface + (1.0 - take["opacity"]) * background
    error = linear_to_srgb(pred) - take["color"]
    loss = dr.mean(dr.squared_norm(error)) / 3.0
    objective = loss if ROBUST == 0 else dr.mean(dr.sqrt(dr.squared_norm(error) + ROBUST ** 2))
    if SMOOTH > 0:  # neighbours a random offset apart share their albedo
        difference = dr.squared_norm(material.evaluate(take["x"] + jitter)[0] - a)
        objective = objective + SMOOTH * dr.mean(dr.sqrt(difference + SMOOTH_EPS ** 2))
    return objective + (COAT_PENALTY * dr.mean(k) if COAT else 0.0), loss


def albedo_resolution(field) -> dict:
    """The material field's finest grid resolution for a field: ``ALBEDO_COARSER`` times coarser
    than a hash field's own (which training sets to what the images resolve,
    ``config.finest_resolution``), at least the grid's coarsest; {} (the material's default) for
    a field without one. The albedo is smoother than the geometry, and finer cells fit the
    shading's errors as speckle (the race in docs/benchmarks.md)."""
    finest = getattr(field, "options", {}).get("max_resolution")
    if finest is None:
        return {}
    return {"max_resolution": max(int(finest) // ALBEDO_COARSER, MaterialField.BASE_RESOLUTION)}


def fit(checkpoint_path, data_dir, split, seconds: float, seed: int = 0, progress: bool = True) -> dict:
    """Learn the albedo of the field in ``checkpoint_path`` under ``data_dir``'s recorded
    light (or, where it records none, with the light: ``LearnedLight``, written beside the
    checkpoint) from the training ``split``, in about ``seconds`` in all, and add it to the
    checkpoint. Returns what was done (points, seconds of shading, fit steps, loss, light)."""
    light = light_of(data_dir)
    start = time.perf_counter()
    renderer = renderer_of(checkpoint_path)
    targets = surface_targets(renderer, light, split, POINTS if light is not None else ENV_POINTS, seed=seed)
    shaded_s = time.perf_counter() - start
    material = MaterialField(bound=renderer.field.bound, contract=renderer.field.contract, seed=seed + 1,
                             **albedo_resolution(renderer.field))
    learned = None
    if light is None:   # the gauge: twice the pixels' mean linear luminance
        learned = LearnedLight(split.frame.up, 2.0 * float(dr.mean(luminance(srgb_to_linear(targets["color"])))[0]))
        learned.start_from(targets)
    info = fit_albedo(material, targets, max(seconds - shaded_s, 5.0), seed, progress, light=learned)
    where = light_record.path_of(data_dir) if learned is None else learned.write(Path(checkpoint_path).parent)
    info.update(points=dr.width(targets["opacity"]), shading_seconds=shaded_s,
                seconds=time.perf_counter() - start, light=str(where), learned_light=learned is not None)
    checkpoint.save_materials(checkpoint_path, material, info)
    return info
