"""Render time of a trained run through the nerf integrator.

    .venv/bin/python scripts/bench_render.py RUN DATA

Renders, after two warm-up frames each (kernels compiled; the field's evaluation at those
sizes recorded as a frozen function, ``HashField.sampled``): the first test view of DATA at
400x400 and 800x800 (the median of three frames), and the demo's 36-frame turntable at
200x200 after one warm-up frame (its views differ, so their sizes mostly do: traced as a
new view would be); prints a markdown table
of seconds per frame (the turntable: in all) and samples per ray (generated: placed along the
rays; evaluated: field evaluations; coloured: colour network evaluations, per ray for
deferred shading), and the PSNR of the 400x400
frame against the ground truth.

A before/after comparison runs the old commit's own code: check it out beside this one
(``git worktree add /tmp/old COMMIT``) and run this script there with ``PYTHONPATH=/tmp/old``,
on the same machine, one after the other.
"""
import argparse
import time
from pathlib import Path

import numpy as np

import mi_nerf  # noqa: F401
from mi_nerf.data import cameras
from mi_nerf import data
from mi_nerf.apps import evaluate
from mi_nerf.train import metrics

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("data")
args = p.parse_args()

label = "frame"
truth = data.load_split(args.data, "test", limit=1)
ckpt = Path(args.run) / "checkpoint.npz"


def timed(scene, poses):
    """(median seconds per frame, samples per ray (generated, evaluated, coloured), last sRGB image)."""
    seconds, per_ray = [], []
    integrator = scene.integrator()
    for i, img, s, _ in evaluate.render_views(scene, poses, progress=False):
        seconds.append(s)
        n = img.shape[0] * img.shape[1]
        per_ray.append((integrator.generated / n, integrator.evaluated / n, integrator.colored / n))
    return float(np.median(seconds)), np.mean(per_ray, axis=0), img


rows = []
for res in (400, 800):
    scene = evaluate.nerf_scene(ckpt, truth.poses[0], res, res, truth.camera_angle_x)
    timed(scene, [truth.poses[0]] * 2)  # warm-up: compiles the kernels, records at these sizes
    s, per_ray, img = timed(scene, [truth.poses[0]] * 3)
    psnr = ""
    if res == truth.width:
        psnr = f"{metrics.psnr(np.clip(img[..., :3], 0, 1), truth.images[0]):.2f}"
    rows.append((f"{res}x{res}, test view 0", s, per_ray, psnr))
poses = cameras.orbit_poses(36, 4.0, 25.0)
scene = evaluate.nerf_scene(ckpt, poses[0], 200, 200, truth.camera_angle_x)
timed(scene, poses[:1])
t0 = time.perf_counter()
s, per_ray, _ = timed(scene, poses)
rows.append(("turntable, 36 frames at 200x200 (total)", time.perf_counter() - t0, per_ray, ""))

print(f"| {label} | seconds | samples per ray: generated / evaluated / coloured | PSNR |")
print("|---|---|---|---|")
for name, s, (gen, ev, col), psnr in rows:
    print(f"| {name} | {s:.2f} | {gen:.1f} / {ev:.1f} / {col:.1f} | {psnr} |")
