"""Fitting what a trained field's surface is made of, under the light its photos were taken in
(``mi-nerf train DATA RUN --materials``).

The emissive field is trained first (``loop.train``, the budget's first 1 - ``SHARE``); its
geometry then stays fixed, and ``fit`` learns its materials (``fields.material.MaterialField``:
a diffuse albedo a and a clear coat's weight k) so that, under the dataset's recorded light
(``data.light``), Mitsuba's light transport reproduces the training images:

    C(r) = O(r) [a(x_r) S(x_r) + k(x_r) R(x_r, d_r)] + (1 - O(r)) c_bg       (linear),

for a training ray r of direction d_r, opacity O, expected surface point x_r; S is the radiance
a white Lambertian surface there reflects (``render.irradiance.reflected``: direct light with
the field's own shadows, one bounce of indirect light read from the emissive field), R what a
clear coat reflects toward the camera (``render.irradiance.coat``: under a sky, its
reflection; without it, that reflection is painted into the albedo, bluish on every colour).
Neither depends on the materials, so they are computed once per surface point, and the fit is
a regression of a(x), k(x) on the pixels' colours (``fit_albedo``'s robust objective). The
shading normals are ``render.normals.probe``'s, as the ``nerf`` integrator's lit field uses.
What the photos show beyond these two lobes (a metal, a rough coat, subsurface light) the
model cannot.

The points are ``POINTS`` pixels drawn at random from every training view where the field
is opaque and, where the data has alpha, the image too (both > ``MIN_OPACITY``: not the edges,
whose colour is part background), at their centres.
"""
from __future__ import annotations

import math
import time

import drjit as dr
import mitsuba as mi
import numpy as np

from . import checkpoint
from .metrics import mse_to_psnr
from ..data import cameras, light as light_record
from ..errors import InputError
from ..fields.material import MaterialField
from ..progress import bar as progress_bar
from ..render.placement import Placement
from ..render import irradiance
from ..render.srgb import linear_to_srgb, srgb_to_linear
from ..render.tracing import FieldRenderer

# The share of a --minutes budget the materials take (the surface points' light, then the fit).
SHARE = 0.3
POINTS = 1 << 18
SAMPLES = 16  # directions per point and strategy (``irradiance.reflected``)
MIN_OPACITY = 0.95
BATCH = 1 << 14
LR = 1e-2
COAT = True
ROBUST = 0.01
SMOOTH = 1.0
SMOOTH_RADIUS = 0.03
COAT_PENALTY = 0.01


def renderer_of(path) -> FieldRenderer:
    """A ``FieldRenderer`` of checkpoint ``path`` in the data's coordinates (its frame placed
    by the identity), as it was trained to render."""
    field, meta, grid = checkpoint.load(path)
    r = meta.get("render") or {}
    return FieldRenderer(field, grid, int(r.get("samples", 192)), float(r.get("near", 2.0)), float(r.get("far", 6.0)),
                         placement=Placement(None, checkpoint.frame_of(meta, path)),
                         background=tuple(r.get("background", (1.0, 1.0, 1.0))))


def light_of(data_dir):
    """The Mitsuba scene of the dataset's recorded light, or an error naming the folder."""
    path = light_record.path_of(data_dir)
    if path is None:
        raise InputError(f"--materials: {data_dir} records no light ({light_record.FILE}): it was not rendered by "
                         "`mi-nerf dataset` (a capture, or an older dataset); learning an unknown light is not "
                         "built yet")
    try:
        return mi.load_file(str(path))
    except Exception as e:  # noqa: BLE001  (Mitsuba raises RuntimeError with its own message)
        raise InputError(f"Mitsuba cannot load {path}: {e}") from None


def surface_targets(renderer, light, split, points: int = POINTS, samples: int = SAMPLES, seed: int = 0) -> dict:
    """The fit's data: per surface point (up to ``points``) its field-frame position ``x``,
    opacity, shading S (linear) and the pixel's sRGB colour."""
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
    shading = irradiance.reflected(renderer, light, x, normal, samples, seed)
    coat = irradiance.coat(renderer, light, x, normal, dr.gather(mi.Vector3f, d, idx), seed=seed)
    color = split.images[view[keep], pixel[keep] // w, pixel[keep] % w]
    return dict(x=renderer.field_points(x), opacity=dr.gather(mi.Float, opacity, idx), shading=shading, coat=coat,
                color=mi.Color3f(color.T.astype(np.float32)), background=srgb_to_linear(mi.Color3f(split.background)))


def fit_albedo(material: MaterialField, targets: dict, seconds: float, seed: int = 0, progress: bool = True,
               steps: int | None = None) -> dict:
    """Adam on ``material``'s parameters for ``seconds`` (or ``steps`` steps): batches of
    ``BATCH`` of the targets' points. The objective is robust, Charbonnier's sqrt(|e|^2 +
    ``ROBUST``^2) of the sRGB error e (a point whose light was misjudged, by a shadow the field
    casts wrongly, is an outlier; squares would paint it into the albedo), plus ``SMOOTH`` times
    |a(x) - a(x + u)|^2, u ~ N(0, ``SMOOTH_RADIUS``^2) per axis (TensoIR's albedo smoothness:
    surfaces are mostly of one paint), plus ``COAT_PENALTY`` times the mean coat weight (a coat
    only where the data needs one). Returns the last batch's mean squared error and the steps
    taken."""
    opt = mi.ad.Adam(lr=LR, beta_1=0.9, beta_2=0.99, epsilon=1e-15)
    for name, value in material.params.items():
        opt[name] = value
    n = dr.width(targets["opacity"])
    rng = np.random.default_rng(seed + 1)
    deadline, done, loss_value = time.perf_counter() + seconds, 0, math.nan
    bar = progress_bar(total=None, desc="fitting the albedo", unit="it", disable=not progress)
    while (steps is None and time.perf_counter() < deadline) or (steps is not None and done < steps):
        idx = mi.UInt32(rng.integers(0, n, BATCH).astype(np.uint32))
        take = {k: dr.gather(type(v), v, idx) for k, v in targets.items() if k != "background"}
        material.set_params({k: opt[k] for k in material.params})
        jitter = mi.Vector3f(*[mi.Float(rng.normal(0, SMOOTH_RADIUS, BATCH).astype(np.float32)) for _ in range(3)])
        objective, loss = objective_of(material, take, targets["background"], jitter)
        dr.backward(objective)
        opt.step()
        loss_value, done = float(loss[0]), done + 1
        bar.update(1)
        bar.set_postfix(psnr=f"{mse_to_psnr(loss_value):.2f}", refresh=False)
    bar.close()
    material.set_params({k: opt[k] for k in material.params})
    return {"steps": done, "loss": loss_value}


def objective_of(material: MaterialField, take: dict, background, jitter) -> tuple:
    """(the fit's objective, the mean squared sRGB error) on the points ``take`` (a batch of
    ``surface_targets``), ``jitter`` the smoothness term's offsets (see ``fit_albedo``)."""
    a, k = material.evaluate(take["x"])
    surface = a * take["shading"] + (k * take["coat"] if COAT else 0.0)
    pred = take["opacity"] * surface + (1.0 - take["opacity"]) * background
    error = linear_to_srgb(pred) - take["color"]
    loss = dr.mean(dr.squared_norm(error)) / 3.0
    objective = loss if ROBUST == 0 else dr.mean(dr.sqrt(dr.squared_norm(error) + ROBUST ** 2))
    if SMOOTH > 0:  # neighbours a random offset apart share their albedo
        objective = objective + SMOOTH * dr.mean(dr.squared_norm(material.evaluate(take["x"] + jitter)[0] - a))
    if COAT:  # the coat only where it explains what the albedo cannot (under an even sky a
        # coat's reflection is a constant that the albedo explains as well)
        objective = objective + COAT_PENALTY * dr.mean(k)
    return objective, loss


def fit(checkpoint_path, data_dir, split, seconds: float, seed: int = 0, progress: bool = True) -> dict:
    """Learn the albedo of the field in ``checkpoint_path`` under ``data_dir``'s recorded
    light from the training ``split``, in about ``seconds`` in all, and add it to the
    checkpoint. Returns what was done (points, seconds of shading, fit steps, loss)."""
    light = light_of(data_dir)
    start = time.perf_counter()
    renderer = renderer_of(checkpoint_path)
    targets = surface_targets(renderer, light, split, seed=seed)
    shaded_s = time.perf_counter() - start
    material = MaterialField(bound=renderer.field.bound, contract=renderer.field.contract, seed=seed + 1)
    info = fit_albedo(material, targets, max(seconds - shaded_s, 5.0), seed, progress)
    info.update(points=dr.width(targets["opacity"]), shading_seconds=shaded_s,
                seconds=time.perf_counter() - start, light=str(light_record.path_of(data_dir)))
    checkpoint.save_materials(checkpoint_path, material, info)
    return info
