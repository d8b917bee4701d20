"""The unbounded benchmark: a capture whose scene reaches the horizon, rendered by Mitsuba.

An object (the capture tests' ball and box) on a textured ground plane that runs 500 m to
the horizon, boxes and towers 6 to 60 m behind it, an environment sky and a sun; 60
cameras orbit the object at 1.4 m (``tests/captures.poses``), a 9:16 pinhole at 270x480, JPEGs,
in Instant-NGP's layout without ``aabb_scale`` (so nothing says how far the scene reaches).
Each configuration trains in a fresh process (``mi-nerf train CAPTURE RUN --res 270 --minutes
10``) and is scored on the held-out frames (every 8th, rendered at more samples per pixel).

    python scripts/bench_unbounded.py OUT [--frames 60 --spp 16 --held-out-spp 64 --minutes 10
                                           --configs contracted,bounded]

Writes OUT/unbounded.md (the table) and OUT/unbounded.json.
"""
import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import mi_nerf  # noqa: E402,F401
import captures  # noqa: E402
from harness import train_and_score  # noqa: E402
import imageio.v3 as iio  # noqa: E402
import mitsuba as mi  # noqa: E402
import numpy as np  # noqa: E402

from mi_nerf.data import cameras, images  # noqa: E402

# name -> extra options of mi-nerf train
CONFIGS = {"contracted": [], "bounded": ["--contract", "0"]}
GROUND = 0.75  # the ground's height (the capture tests' table top), Y up


def _textured(seed: int, rgb, tiles: float = 1.0) -> dict:
    texture = {"type": "bitmap", "bitmap": captures.noise_bitmap(seed, rgb),
               "to_uv": mi.ScalarTransform4f().scale([tiles, tiles, 1.0])}
    return {"type": "diffuse", "reflectance": texture}


def scene_dict() -> dict:
    """The object on the ground, the far shapes, the sky and the sun (Y up)."""
    t, c = mi.ScalarTransform4f, captures.CENTRE.tolist()
    room = captures.scene_dict()
    shapes = {
        "ground": {"type": "rectangle", "to_world": t().translate([c[0], GROUND, c[2]]) @ t().rotate([1, 0, 0], -90)
                   @ t().scale(500.0), "bsdf": _textured(0, (0.5, 0.45, 0.35), tiles=250.0)},
        "ball": room["ball"], "box": room["box"],
        "sky": {"type": "envmap", "filename": str(ROOT / "scenes" / "sky.exr"), "scale": 1.0},
        "sun": {"type": "directional", "direction": [0.4, -1.0, 0.3], "irradiance": {"type": "rgb", "value": 2.0}},
    }
    rng = np.random.default_rng(1)
    for k in range(14):  # boxes and towers at 6 to 60 m, all around
        phi, dist = 2.0 * math.pi * k / 14 + rng.uniform(0, 0.3), 6.0 * 10.0 ** rng.uniform(0, 1)
        size = dist * rng.uniform(0.05, 0.12)
        height = size * rng.uniform(1.0, 4.0)
        at = [c[0] + dist * math.cos(phi), GROUND + height, c[2] + dist * math.sin(phi)]
        shapes[f"far{k}"] = {"type": "cube", "to_world": t().translate(at) @ t().rotate([0, 1, 0], float(rng.uniform(0, 90)))
                             @ t().scale([size, height, size]),
                             "bsdf": _textured(10 + k, rng.uniform(0.2, 0.9, 3).tolist(), tiles=2.0)}
    return {"type": "scene", "integrator": {"type": "path", "max_depth": 3}, **shapes}


def render(folder: Path, frames: int, width: int, height: int, spp: int, held_out_spp: int) -> None:
    """The frames as JPEGs in ``folder``/images and a transforms.json (no aabb_scale)."""
    (folder / "images").mkdir(parents=True, exist_ok=True)
    scene = mi.load_dict(scene_dict())
    focal = 0.8 * height
    fov = 2.0 * math.atan(0.5 * width / focal)
    poses = captures.poses(frames)
    for i, pose in enumerate(poses):
        n = held_out_spp if i % 8 == 0 else spp
        cam = mi.load_dict(cameras.perspective_sensor_dict(pose, width, height, fov, spp=n))
        rgb = np.array(mi.render(scene, sensor=cam, spp=n, seed=i))[..., :3]
        srgb = np.round(np.clip(images.linear_to_srgb(rgb), 0, 1) * 255).astype(np.uint8)
        iio.imwrite(folder / "images" / f"frame_{i:04d}.jpg", srgb, extension=".jpg", quality=95)
    meta = {"fl_x": focal, "fl_y": focal, "cx": width / 2, "cy": height / 2, "w": width, "h": height,
            "frames": [{"file_path": f"images/frame_{i:04d}", "transform_matrix": p.tolist()}
                       for i, p in enumerate(poses)]}
    images.atomic_write_text(folder / "transforms.json", json.dumps(meta, indent=1))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--width", type=int, default=270)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--held-out-spp", type=int, default=64)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--configs", default="contracted,bounded")
    args = p.parse_args()
    out = Path(args.out)
    data = out / "capture"
    if not (data / "transforms.json").exists():
        t0 = time.perf_counter()
        render(data, args.frames, args.width, args.height, args.spp, args.held_out_spp)
        print(f"rendered {args.frames} frames in {time.perf_counter() - t0:.0f} s", flush=True)
    rows = []
    for name in args.configs.split(","):
        scores = train_and_score(data, out / name, ["--res", args.width, "--minutes", args.minutes, *CONFIGS[name]])
        rows.append({"config": name, "options": " ".join(CONFIGS[name]), **scores})
        print(rows[-1], flush=True)
    lines = ["| configuration | options | held-out PSNR (dB) | at each frame's own exposure (dB) | SSIM | steps | "
             "render s/view | samples/ray |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['config']} | {r['options'] or 'defaults'} | {r['psnr']:.2f} | {r['psnr_own_exposure']:.2f} | "
              f"{r['ssim']:.3f} | {r['steps']} | {r['seconds_per_view']:.2f} | {r['samples_per_ray']:.1f} |"
              for r in rows]
    images.atomic_write_text(out / "unbounded.md", "\n".join(lines) + "\n")
    images.atomic_write_text(out / "unbounded.json", json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
