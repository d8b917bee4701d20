"""Evaluation of a trained run: render a split through the ``nerf`` integrator, score it.

``evaluate`` builds a Mitsuba scene whose integrator is ``nerf`` with the run's checkpoint
and whose sensor matches the dataset's cameras, renders every view of the split (or the
first ``views``), and writes into the run folder::

    metrics.json                 mean psnr / ssim (a capture's also at each frame's own exposure:
                                 ``metrics.psnr_own_exposure``), per-view values, render seconds
    eval_<split>/r_<i>.png       ground truth | render | error (|difference| x 4), side by side
    eval_<split>/transforms*.json  the poses scored on, where they were refined
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import mitsuba as mi
import numpy as np

from ..data import cameras, images
from .. import data
from ..train import checkpoint, metrics, rundir
from ..train import poses as pose_module
from ..train.loop import load_config
from ..train.step import refine_views
from ..plugins import sensor as opencv_sensor
from ..progress import bar as progress_bar


def nerf_scene(checkpoint_path, c2w, width: int, height: int, camera_angle_x: float, aovs: str = "",
               intrinsics=None, **integrator) -> mi.Scene:
    """A scene of one camera and the nerf integrator rendering a checkpoint.

    The camera is Mitsuba's ``perspective`` of ``camera_angle_x``, or with ``intrinsics``
    (a ``cameras.INTRINSICS`` row) the ``opencv`` sensor of that real camera.
    ``integrator``: parameters of the integrator to set (samples, near, far, background);
    the others default to how the checkpoint was trained.
    """
    if intrinsics is None:
        sensor = cameras.perspective_sensor_dict(c2w, width, height, camera_angle_x)
    else:
        sensor = opencv_sensor.sensor_dict(c2w, width, height, intrinsics)
    sensor["film"]["pixel_format"] = "rgb"
    if "background" in integrator:
        integrator["background"] = mi.ScalarColor3f(integrator["background"])
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "nerf", "checkpoint": str(checkpoint_path), "aovs": aovs,
                       **{k: v for k, v in integrator.items() if v is not None}},
        "sensor": sensor,
    })


def render_views(scene: mi.Scene, poses, progress: bool = True, desc: str = "rendering", intrinsics=None):
    """Yield (index, sRGB image (H, W, C) float32, seconds, field evaluations) per pose (and
    per ``intrinsics`` row, for a scene of ``opencv`` sensor)."""
    sensor = scene.sensors()[0]
    params = mi.traverse(sensor)
    for i, c2w in enumerate(progress_bar(poses, desc=desc, unit="view", disable=not progress)):
        if intrinsics is not None:
            sensor.set_view(cameras.mitsuba_to_world(c2w), intrinsics[i])
        else:
            params["to_world"] = cameras.mitsuba_to_world(c2w)
            params.update()
        t0 = time.perf_counter()
        img = np.array(mi.render(scene, sensor=sensor), dtype=np.float32)
        seconds = time.perf_counter() - t0
        img[..., :3] = images.linear_to_srgb(img[..., :3])
        yield i, img, seconds, scene.integrator().evaluated


POSE_STEPS = 200   # test-time pose refinement's steps (of 4 096 rays), for refined runs


def evaluate(run_dir, data_dir, split: str = "test", views: int | None = None,
             res: int | None = None, samples: int | None = None, progress: bool = True,
             pose_steps: int | None = None) -> dict:
    """Render and score ``split``; writes metrics.json and eval_<split>/ into the run.

    A run trained with refined poses (``--refine-poses``) is scored on refined poses: its
    training views on the poses it learned; held-out views on their given poses mapped into
    the field's aligned frame, then refined against the frozen field for ``pose_steps``
    steps (``train.step.refine_views``; default ``POSE_STEPS``; 0: the aligned poses alone).
    ``metrics.json`` says which (``poses``)."""
    run = Path(run_dir)
    ckpt = rundir.checkpoint_path(run)
    meta, arrays = checkpoint.read(ckpt)  # fail early, naming the file, if it is missing or broken
    trained = meta.get("render") or {}
    background = tuple(trained.get("background", (1.0, 1.0, 1.0)))
    if res is None and rundir.config_path(run).exists():
        res = rundir.read_config(run).get("res")  # the width it was trained at
    truth = data.load_split(data_dir, split, background=background, res=res, limit=views)
    view_poses, pose_note = truth.poses, "given"
    if f"extra/{pose_module.NAME}" in arrays:
        view_poses, pose_note = _refined_poses(run, ckpt, meta, arrays, truth, split,
                                               POSE_STEPS if pose_steps is None else pose_steps, progress)
    # A real camera (its own principal point, focal lengths, distortion) renders through the
    # opencv sensor, on the frame's own pixels.
    intrinsics = truth.sensor_intrinsics
    scene = nerf_scene(ckpt, view_poses[0], truth.width, truth.height, truth.camera_angle_x,
                       intrinsics=None if intrinsics is None else intrinsics[0], samples=samples)
    samples = scene.integrator().samples
    out_dir = run / f"eval_{split}"
    per_view = []
    for i, img, seconds, evaluated in render_views(scene, view_poses, progress, desc=f"evaluating {split}",
                                                   intrinsics=intrinsics):
        render, gt = np.clip(img[..., :3], 0, 1), truth.images[i]
        per_view.append({"view": i, "file": str(truth.files[i]), **_scores(render, gt, truth.capture),
                         "seconds": seconds, "samples_per_ray": evaluated / (truth.width * truth.height)})
        error = np.clip(np.abs(render - gt) * 4.0, 0, 1)
        images.write_png(out_dir / f"r_{i}.png", np.concatenate([gt, render, error], axis=1))
    result = {
        "split": split, "views": len(per_view), "width": truth.width, "height": truth.height, "poses": pose_note,
        "samples": samples,
        "field": scene.integrator().field.kind,
        "params": scene.integrator().field.n_params(),
        "param_bytes": 4 * scene.integrator().field.n_params(),
        "occupied": scene.integrator().grid.occupied_fraction() if scene.integrator().grid else 1.0,
        "samples_per_ray": float(np.mean([v["samples_per_ray"] for v in per_view])),
        **{key: float(np.mean([v[key] for v in per_view])) for key in SCORES if key in per_view[0]},
        # The first view includes kernel compilation; report the steady-state time as well.
        "seconds_per_view": float(np.mean([v["seconds"] for v in per_view])),
        "seconds_per_view_after_first": float(np.mean([v["seconds"] for v in per_view[1:]]))
        if len(per_view) > 1 else per_view[0]["seconds"],
        "per_view": per_view,
    }
    if pose_note != "given" and truth.source is not None:   # the poses scored on, in the data's layout
        data.write_poses(truth, view_poses, out_dir / truth.source.name)
    images.atomic_write_text(rundir.metrics_path(run), json.dumps(result, indent=2))
    return result


# The per-view scores whose means metrics.json holds (``_scores``).
SCORES = ("psnr", "ssim", "psnr_own_exposure")


def _scores(render, truth, capture: bool) -> dict:
    """PSNR and SSIM of a view; of a capture's (photos) also the PSNR at its own exposure."""
    scores = {"psnr": metrics.psnr(render, truth), "ssim": metrics.ssim(render, truth)}
    if capture:
        scores["psnr_own_exposure"] = metrics.psnr_own_exposure(render, truth)
    return scores


def _refined_poses(run, ckpt, meta, arrays, truth, split: str, steps: int, progress: bool) -> tuple:
    """(poses (N, 4, 4) in the data's coordinates, what they are) to score a refined run on."""
    frame = checkpoint.frame_of(meta, ckpt)
    if split == "train":   # the training views' own refined poses, as the field was saved
        correction = arrays[f"extra/{pose_module.NAME}"].astype(np.float64)[:len(truth)]
        refined = pose_module.apply(truth.field_poses, correction)
        return frame.poses_to_world(refined), "refined in training"
    if steps == 0:
        return truth.poses, "given, aligned to the refined training poses"
    poses = refine_views(ckpt, truth, load_config(run), steps, progress=progress)
    return poses, f"given, aligned to the refined training poses, then {steps} steps of test-time refinement"
