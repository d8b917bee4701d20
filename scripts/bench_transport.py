"""The field alone through the two transports: camera (sRGB compositing, as trained) against
path (linear compositing, the field in the light transport), on a dataset's test views.

    .venv/bin/python scripts/bench_transport.py RUN DATA [--views 10]

Renders each test view of DATA through RUN's checkpoint twice: with ``transport="camera"``
over the trained background, and with ``transport="path"`` in a scene whose only light is a
constant environment of the trained background's radiance (no shapes: every path is the
camera's segment through the field, then the environment). Scores both against the ground
truth (sRGB PSNR and SSIM, the views' mean, as ``mi-nerf eval``) and prints a markdown table with the seconds per frame
(after one warm-up frame each).
"""
import argparse
import time
from pathlib import Path

import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401
from mi_nerf import data
from mi_nerf.data import cameras, images
from mi_nerf.train import checkpoint, metrics, rundir

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("data")
p.add_argument("--views", type=int, default=10)
args = p.parse_args()

ckpt = rundir.checkpoint_path(Path(args.run))
meta, _ = checkpoint.read(ckpt)
background = meta.get("render", {}).get("background", [1.0, 1.0, 1.0])
truth = data.load_split(args.data, "test", limit=args.views)


def scene(transport: str):
    sensor = cameras.perspective_sensor_dict(truth.poses[0], truth.width, truth.height, truth.camera_angle_x)
    sensor["film"]["pixel_format"] = "rgb"
    linear = [float(v) for v in images.srgb_to_linear(np.asarray(background, np.float64))]
    extra = {"env": {"type": "constant", "radiance": {"type": "rgb", "value": linear}}} if transport == "path" else {}
    return mi.load_dict({"type": "scene", "sensor": sensor, **extra,
                         "integrator": {"type": "nerf", "checkpoint": str(ckpt), "transport": transport,
                                        "max_depth": 1}})


print("| transport | test PSNR | SSIM | seconds per frame |\n|---|---|---|---|")
for transport in ("camera", "path"):
    s = scene(transport)
    params = mi.traverse(s.sensors()[0])
    scores, seconds = [], []
    for i, c2w in enumerate([truth.poses[0], *truth.poses]):
        params["to_world"] = cameras.mitsuba_to_world(c2w)
        params.update()
        t0 = time.perf_counter()
        img = images.linear_to_srgb(np.array(mi.render(s, spp=1), dtype=np.float32)[..., :3])
        if i == 0:
            continue  # warm-up
        seconds.append(time.perf_counter() - t0)
        ref = truth.images[i - 1]
        scores.append((metrics.psnr(np.clip(img, 0, 1), ref), metrics.ssim(np.clip(img, 0, 1), ref)))
    # (the mean of the views' PSNR and SSIM, as mi-nerf eval reports them)
    print(f"| {transport} | {np.mean([p for p, _ in scores]):.2f} | {np.mean([s for _, s in scores]):.3f} | "
          f"{np.mean(seconds):.2f} |", flush=True)
