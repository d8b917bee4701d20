"""The live view's frame rates: a moving camera and a frame at rest, 512 pixels wide.

    .venv/bin/python scripts/bench_viewer.py RUN DATA [--frames 30]

Renders through ``fieldview.FieldView`` (what ``mi-nerf view`` renders) along the default camera
path of DATA's training cameras at 16:9: first a moving camera (``liveview.LiveView``'s size for
the measured rate: each frame a new pose, after a warm-up pass over the moving heights), then
each pose at rest, 512 wide (the median of three, with the field evaluations per ray); prints a
markdown table.
"""
import argparse
import time

import numpy as np

import mi_nerf  # noqa: F401
from mi_nerf import data
from mi_nerf.apps import fieldview, liveview
from mi_nerf.data import camerapath

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("data")
p.add_argument("--frames", type=int, default=30)
args = p.parse_args()

path = camerapath.default_path(data.load_split(args.data, "train", limit=100), frames=args.frames)
cams = [liveview.Camera.of(c2w, np.radians(50.0), 16 / 9) for c2w in path.poses]
field = fieldview.FieldView(args.run, path.poses[0])
loop = liveview.LiveView(field.render, lambda *a: None, fps=10.0, max_width=512)
for h in liveview.HEIGHTS[:3]:   # warm-up: compile the moving sizes and the full size
    field.render(cams[0], round(h * 16 / 9), h)
field.render(cams[0], *loop.full_size(cams[0], None))
sizes, t0 = [], time.perf_counter()
for cam in cams:
    loop.request(cam)
    loop.step()
    sizes.append(loop.moving_size(cam, None))
moving = len(cams) / (time.perf_counter() - t0)
rest, per_ray = [], []
for cam in cams[:3]:
    t = time.perf_counter()
    w, h = loop.full_size(cam, None)
    field.render(cam, w, h)
    rest.append(time.perf_counter() - t)
    per_ray.append(field.renderer.evaluated / (w * h))
heights = sorted({h for _, h in sizes})
print("| camera | frames per second | size |")
print("|---|---|---|")
print(f"| moving | {moving:.1f} | {', '.join(str(h) for h in heights)} pixels tall |")
print(f"| at rest, 512 wide | {1 / np.median(rest):.1f} ({np.median(rest):.2f} s a frame, "
      f"{np.median(per_ray):.1f} field evaluations per ray) | 512x288 |")
