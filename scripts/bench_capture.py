"""The capture benchmark: the room capture of the tests (tests/captures.py: an object on a
table in a textured room, a distorted 9:16 phone camera, JPEGs with per-frame exposure
changes) at a phone's 540x960, in Instant-NGP's layout and in nerfstudio's, trained with the
defaults and without the per-frame exposure.

    python scripts/bench_capture.py OUT [--size 7.5 --frames 60 --spp 16 --held-out-spp 64
                                         --res 270 --minutes 10 --configs ...]

Each configuration trains in a fresh process (``mi-nerf train CAPTURE RUN --res 270
--minutes 10``) and is scored on the held-out frames (every 8th) through the ``opencv``
sensor (``mi-nerf eval``). Writes OUT/capture.md (the table) and OUT/capture.json.
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import mi_nerf  # noqa: E402,F401
import captures  # noqa: E402
from harness import train_and_score  # noqa: E402

# name -> (layout, extra options of mi-nerf train)
CONFIGS = {
    "ngp": ("ngp", []),
    "ngp-no-exposure": ("ngp", ["--no-exposure"]),
    "nerfstudio": ("nerfstudio", []),
    "ngp-object-box": ("ngp", ["--bound", "1.5"]),
    # nerfstudio's layout has no aabb_scale: contracted by default; bounded as before contraction.
    "nerfstudio-bounded": ("nerfstudio", ["--contract", "0"]),
}

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("out")
p.add_argument("--size", type=float, default=7.5, help="times the tests' 72x128 (7.5: 540x960)")
p.add_argument("--frames", type=int, default=60)
p.add_argument("--spp", type=int, default=16)
p.add_argument("--held-out-spp", type=int, default=64, help="samples per pixel of the held-out frames")
p.add_argument("--res", type=int, default=270, help="the width to train and evaluate at")
p.add_argument("--minutes", type=float, default=10.0)
p.add_argument("--configs", default="ngp,ngp-no-exposure,nerfstudio")
args = p.parse_args()
out = Path(args.out)
ngp, ns = out / "capture", out / "capture_ns"
if not (ngp / "transforms.json").exists():
    t0 = time.perf_counter()
    captures.render(ngp, spp=args.spp, size=args.size, frames=args.frames, held_out_spp=args.held_out_spp)
    captures.write_ngp(ngp, size=args.size, frames=args.frames)
    print(f"rendered {args.frames} frames in {time.perf_counter() - t0:.0f} s", flush=True)
if not (ns / "transforms.json").exists():
    ns.mkdir(parents=True, exist_ok=True)
    if not (ns / "images").exists():
        os.symlink((ngp / "images").resolve(), ns / "images")
    captures.write_nerfstudio(ns, test=None, size=args.size, frames=args.frames)
rows = []
for name in args.configs.split(","):
    layout, extra = CONFIGS[name]
    data, run = (ngp if layout == "ngp" else ns), out / name
    scores = train_and_score(data, run, ["--res", args.res, "--minutes", args.minutes, *extra])
    rows.append({"config": name, "layout": layout, "options": " ".join(extra), **scores})
    print(rows[-1], flush=True)
lines = ["| configuration | layout | options | held-out PSNR (dB) | at each frame's own exposure (dB) | SSIM | steps | "
         "render s/view | samples/ray |", "|---|---|---|---|---|---|---|---|---|"]
lines += [f"| {r['config']} | {r['layout']} | {r['options'] or 'defaults'} | {r['psnr']:.2f} | "
          f"{r['psnr_own_exposure']:.2f} | {r['ssim']:.3f} | "
          f"{r['steps']} | {r['seconds_per_view']:.2f} | {r['samples_per_ray']:.1f} |" for r in rows]
(out / "capture.md").write_text("\n".join(lines) + "\n")
(out / "capture.json").write_text(json.dumps(rows, indent=2))
print("\n".join(lines))
