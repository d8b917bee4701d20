"""Whether a capture's novel views look at what its cameras saw: each frame of the default camera
path (``camerapath.default_path``) against the old turntable (an orbit about the field's centre
at the cameras' median distance and elevation), rendered from a run.

    .venv/bin/python scripts/bench_path.py RUN DATA [--frames 24 --width 160]

Per frame: the mean opacity, and the sharpness (the mean absolute Laplacian of the grey image)
as a ratio to the sharpness of the nearest training camera's render at the same size (a frame
that looks into untrained space is fog: blurred, ratio well below 1). Prints a markdown table:
for each path, the least and the median over its frames of both, and how many frames have a
ratio under 0.5.
"""
import argparse

import numpy as np

import mi_nerf  # noqa: F401
from mi_nerf import data
from mi_nerf.apps import fieldview
from mi_nerf.apps.liveview import Camera
from mi_nerf.data import camerapath

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("data")
p.add_argument("--frames", type=int, default=24)
p.add_argument("--width", type=int, default=160)
args = p.parse_args()

split = data.load_split(args.data, "train")
default = camerapath.default_path(split, frames=args.frames)
turntable = camerapath.CameraPath(
    split.frame.poses_to_world(camerapath.orbit(args.frames, split.field_poses[:, :3, 3])), default.fov,
    default.width, default.height, default.fps)
view = fieldview.FieldView(args.run, default.poses[0])
width = args.width
height = round(width * default.height / default.width)
fov_y = np.radians(float(default.fov[0]))


def frame(c2w, show):
    view.show = show
    return view.render(Camera.of(c2w, fov_y, width / height), width, height)


def sharpness(rgb) -> float:
    g = rgb.mean(-1)
    lap = 4 * g[1:-1, 1:-1] - g[:-2, 1:-1] - g[2:, 1:-1] - g[1:-1, :-2] - g[1:-1, 2:]
    return float(np.abs(lap).mean())


reference = [sharpness(frame(c2w, "RGB")) for c2w in split.poses]
centres = split.poses[:, :3, 3]
print(f"| path ({args.frames} frames, {width}x{height}) | mean opacity: least, median | sharpness / nearest "
      "training view's: least, median | frames under 0.5 |")
print("|---|---|---|---|")
for name, path in (("default (the demo's)", default), ("turntable (before)", turntable)):
    opacity, ratio = [], []
    for c2w in path.poses:
        nearest = int(np.argmin(np.linalg.norm(centres - c2w[:3, 3], axis=1)))
        ratio.append(sharpness(frame(c2w, "RGB")) / max(reference[nearest], 1e-9))
        opacity.append(float(frame(c2w, "opacity").mean()))
    print(f"| {name} | {min(opacity):.3f}, {np.median(opacity):.3f} | {min(ratio):.2f}, {np.median(ratio):.2f} | "
          f"{sum(r < 0.5 for r in ratio)} |")
