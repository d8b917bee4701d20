"""A capture's figures: the room capture of the tests (tests/captures.py: an object on a
table in a textured room, a distorted 9:16 phone camera, JPEGs with per-frame exposure,
Instant-NGP's layout) at a larger size, trained with and without the levers of a capture.

    python scripts/bench_capture.py OUT [--size 2 --frames 40 --spp 32 --minutes 2]

Each configuration trains in a fresh process (``mi-nerf train``) for the same budget and is
scored on the held-out frames (every 8th) through the ``opencv`` sensor (``mi-nerf eval``).
Writes OUT/capture.md (the table) and OUT/capture.json.
"""
import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import mi_nerf  # noqa: E402,F401
import captures  # noqa: E402

CONFIGS = {
    "object box only": ["--bound", "1.5", "--no-exposure"],
    "room box (aabb_scale 4)": ["--no-exposure"],
    "room box + exposure (default)": [],
}

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("out")
p.add_argument("--size", type=int, default=2, help="times the tests' 72x128")
p.add_argument("--frames", type=int, default=40)
p.add_argument("--spp", type=int, default=32)
p.add_argument("--minutes", type=float, default=2.0)
p.add_argument("--configs", default=",".join(CONFIGS))
args = p.parse_args()
out = Path(args.out)
data = out / "capture"
if not (data / "transforms.json").exists():
    t0 = time.perf_counter()
    captures.render(data, spp=args.spp, size=args.size, frames=args.frames)
    captures.write_ngp(data, size=args.size, frames=args.frames)
    print(f"rendered {args.frames} frames in {time.perf_counter() - t0:.0f} s")
rows = []
for name in args.configs.split(","):
    run = out / name.replace(" ", "_").replace("(", "").replace(")", "").replace("+", "and")
    if not (run / "metrics.json").exists():
        subprocess.run(["mi-nerf", "train", str(data), str(run), "--minutes", str(args.minutes), *CONFIGS[name]],
                       check=True)
        subprocess.run(["mi-nerf", "eval", str(run), str(data)], check=True)
    m = json.loads((run / "metrics.json").read_text())
    log = (run / "train_log.csv").read_text().splitlines()
    rows.append({"config": name, "psnr": m["psnr"], "ssim": m["ssim"], "steps": int(log[-1].split(",")[0]),
                 "seconds_per_view": m["seconds_per_view_after_first"], "samples_per_ray": m["samples_per_ray"]})
    print(rows[-1])
lines = ["| configuration | test PSNR (dB) | SSIM | steps | render s/view | samples/ray |", "|---|---|---|---|---|---|"]
lines += [f"| {r['config']} | {r['psnr']:.2f} | {r['ssim']:.3f} | {r['steps']} | {r['seconds_per_view']:.2f} | "
          f"{r['samples_per_ray']:.1f} |" for r in rows]
(out / "capture.md").write_text("\n".join(lines) + "\n")
(out / "capture.json").write_text(json.dumps(rows, indent=2))
print("\n".join(lines))
