"""Poses from photos against known ones: photos of the textured room (tests/captures.py's room
with noise textures, seen without light; a pinhole of focal length 0.8 height) posed by
``mi-nerf poses``, aligned to the true poses by the similarity of their centres, and fields
trained on the recovered poses (``--refine-poses``) and on the true ones, side by side.

    python scripts/bench_sfm.py OUT [--frames 60 --width 640 --height 480 --minutes 2 --res 320]

OUT/photos (the renders), OUT/recovered (``mi-nerf poses``), OUT/known (the same photos with
the true poses in a transforms.json), OUT/runs. Prints a markdown table: registered frames,
rotation and position errors after alignment (mean, max; position in % of the orbit's
diameter), the seconds of structure from motion, and each field's held-out PSNR (every 8th
frame, each scored with its capture's own poses).
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import mi_nerf  # noqa: E402,F401
import captures  # noqa: E402
from mi_nerf import data  # noqa: E402
from mi_nerf.train import poses as pose_math  # noqa: E402

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("out")
p.add_argument("--frames", type=int, default=60)
p.add_argument("--width", type=int, default=640)
p.add_argument("--height", type=int, default=480)
p.add_argument("--spp", type=int, default=16)
p.add_argument("--minutes", type=float, default=2.0)
p.add_argument("--res", type=int, default=320, help="training and evaluation width")
args = p.parse_args()
out = Path(args.out)
mi_nerf_cmd = [sys.executable, "-m", "mi_nerf.apps.cli"]


def run(cmd):
    print("$", " ".join(map(str, cmd)), flush=True)
    subprocess.run([str(c) for c in cmd], check=True, env={**os.environ, "PYTHONPATH": str(ROOT)})


if not (out / "photos").is_dir():
    captures.render_textured(out / "photos", args.frames, args.width, args.height, args.spp)
truth = captures.poses(args.frames)
if not (out / "known").is_dir():   # the photos with their true poses
    (out / "known" / "images").mkdir(parents=True)
    for f in sorted((out / "photos").iterdir()):
        shutil.copy2(f, out / "known" / "images" / f.name)
    focal = 0.8 * args.height
    meta = {"fl_x": focal, "fl_y": focal, "cx": args.width / 2, "cy": args.height / 2, "w": args.width,
            "h": args.height, "frames": [{"file_path": f"images/frame_{i:04d}.jpg", "transform_matrix": c.tolist()}
                                         for i, c in enumerate(truth)]}
    (out / "known" / "transforms.json").write_text(json.dumps(meta, indent=1))
start = time.perf_counter()
if not (out / "recovered").is_dir():
    run([*mi_nerf_cmd, "poses", out / "photos", out / "recovered"])
sfm_seconds = time.perf_counter() - start

found = []
for split in ("train", "test"):
    views = data.load_split(out / "recovered", split)
    found += [(int(f.stem[6:]), c2w) for f, c2w in zip(views.files, views.poses)]
index = np.array([i for i, _ in found])
c2w = np.array([c for _, c in found])
aligned = pose_math.transform(pose_math.align(c2w, truth[index]), c2w)
rotation, position = pose_math.errors(aligned, truth[index])
diameter = 2.0 * np.linalg.norm(truth[:, :3, 3] - truth[:, :3, 3].mean(0), axis=1).max()
position = 100.0 * position / diameter

psnr = {}
for name, extra in (("known", []), ("recovered", ["--refine-poses"])):
    runs = out / "runs" / name
    if not (runs / "metrics.json").is_file():
        run([*mi_nerf_cmd, "train", out / name, runs, "--minutes", args.minutes, "--res", args.res, *extra])
        run([*mi_nerf_cmd, "eval", runs, out / name, "--split", "test", "--res", args.res])
    psnr[name] = json.loads((runs / "metrics.json").read_text())

print(f"\n{args.frames} photos at {args.width}x{args.height}; fields {args.minutes} minutes at width {args.res}\n")
print("| registered | rotation error, mean / max | position error, mean / max | structure from motion | "
      "held-out PSNR, true poses | recovered poses (refined) |\n|---|---|---|---|---|---|")
metric = lambda m: f"{m['psnr']:.2f} dB"  # noqa: E731
print(f"| {len(found)} of {args.frames} | {rotation.mean():.3f} / {rotation.max():.3f} degrees | "
      f"{position.mean():.3f} / {position.max():.3f}% | {sfm_seconds:.0f} s | {metric(psnr['known'])} | "
      f"{metric(psnr['recovered'])} |")
